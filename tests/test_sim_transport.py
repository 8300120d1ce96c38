"""The sim:// transport on its own (rig/sim/_actuator.py): the URL's options and their ranges, and the byte line
between the driver and the twin — when each byte arrives at 8N1 plus the extra delay, and what each injected fault
does to exactly which frame. A stub stands in for the firmware so every byte's time is known; the last tests use
the real twin (SimActuator) for what only it has (its truth and its sync LED)."""

from __future__ import annotations

import math

import pytest
import serial

from rig.devices import open_actuator
from rig.errors import ConfigError
from rig.hardware import VirtualClock
from rig.sim._actuator import SimTransport, parse_sim_url
from rig.sim._firmware_twin import PlantOptions
from rig.sim._sync_led import level_at

# (option, lowest, highest, what): the physical sense of each option (docs/firmware.md, the plant's data sheet),
# written here as the spec the parser is checked against
RANGES = [("lag_ms", 0, 10_000, "ms"), ("max_speed_mm_s", 0.1, 1000, "mm/s"), ("load", 0, 0.99, "fraction"),
          ("breakaway", 0, 1, "fraction"), ("sag", 0, 0.9, "fraction"), ("backlash_mm", 0, 10, "mm"),
          ("start_mm", -1000, 1000, "mm"), ("stall_at_mm", 0, 1000, "mm"), ("noise_um", 0, 10_000, "um"),
          ("noise_mv", 0, 1000, "mV"), ("pwm_noise_mv", 0, 1000, "mV"), ("pot_nonlin_pct", -10, 10, "%"),
          ("pot_bow_pct", -10, 10, "%"), ("pot_shape", 0, 2, "shape"), ("open_drift_mv_s", 0, 100_000, "mV/s"),
          ("swap_motor", 0, 1, "flag"), ("calibrated", 0, 1, "flag"), ("seed", 0, 2**32 - 1, "integer"),
          ("delay_ms", 0, 10_000, "ms"), ("baud", 300, 10_000_000, "baud")]
TRANSPORT = {"delay_ms": 0.0, "baud": 115200.0}


# --- the URL -------------------------------------------------------------------------------------------------------

def test_no_options_is_the_default_plant_and_line():
    plant, transport = parse_sim_url("sim://")
    assert plant == PlantOptions() and transport == TRANSPORT


def test_options_go_to_the_plant_or_the_line_as_numbers_and_the_seed_as_an_integer():
    plant, transport = parse_sim_url("sim://?lag_ms=30&start_mm=7.5&seed=12&delay_ms=4&baud=9600")
    assert plant == PlantOptions(lag_ms=30.0, start_mm=7.5, seed=12) and type(plant.seed) is int
    assert transport == {"delay_ms": 4.0, "baud": 9600.0}


@pytest.mark.parametrize("key, lo, hi, what", RANGES)
def test_each_option_takes_its_range_inclusive_and_refuses_beyond_it(key, lo, hi, what):
    for ok in (lo, hi):
        parse_sim_url(f"sim://?{key}={ok}")
    step = 1 if key in ("seed", "baud", "pot_shape", "swap_motor", "calibrated") or abs(hi) >= 1000 else 0.01
    for bad in (lo - step, hi + step):
        url = f"sim://?{key}={bad}"
        with pytest.raises(ConfigError) as err:
            parse_sim_url(url)
        value = float(bad) if key != "seed" else int(bad)
        assert str(err.value) == (f"sim:// option {key}={value!r} in {url!r} is out of range ({what}: "
                                  f"{lo:g}..{hi:g})")


def test_an_unknown_option_lists_the_known_ones():
    url = "sim://?lag_ms=3&lagms=3"
    with pytest.raises(ConfigError) as err:
        parse_sim_url(url)
    known = ", ".join(sorted([*PlantOptions.names(), *TRANSPORT]))
    assert str(err.value) == f"unknown sim:// option 'lagms' in {url!r}; known options: {known}"


@pytest.mark.parametrize("value, tail", [("abc", "is not a number"), ("", "is not a number"),
                                         ("nan", "must be a finite number"), ("inf", "must be a finite number"),
                                         ("-inf", "must be a finite number")])
def test_a_value_that_is_no_finite_number_is_refused(value, tail):
    url = f"sim://?load={value}"
    with pytest.raises(ConfigError) as err:
        parse_sim_url(url)
    assert str(err.value) == f"sim:// option load={value!r} in {url!r} {tail}"


@pytest.mark.parametrize("query", ["pot_bow_pct=1&pot_nonlin_pct=1", "pot_bow_pct=1&pot_shape=1"])
def test_the_bow_shorthand_excludes_the_general_pot_options(query):
    url = f"sim://?{query}"
    with pytest.raises(ConfigError) as err:
        parse_sim_url(url)
    assert str(err.value) == (f"sim:// pot_bow_pct in {url!r} is pot_nonlin_pct with pot_shape=0: give one or the "
                              "other")


def test_the_pot_shape_is_a_whole_number():
    for shape in (0, 1, 2):
        assert parse_sim_url(f"sim://?pot_shape={shape}&pot_nonlin_pct=2")[0].pot_shape == shape
    url = "sim://?pot_shape=1.5"
    with pytest.raises(ConfigError) as err:
        parse_sim_url(url)
    assert str(err.value) == f"sim:// pot_shape=1.5 in {url!r} must be 0 (bow), 1 (s) or 2 (wave)"
    parse_sim_url("sim://?pot_bow_pct=2")


# --- the line, against a stub firmware ---------------------------------------------------------------------------------

class StubFirmware:
    """The far end as the transport sees it: takes the host's bytes as they arrive, sends what the test puts in
    ``outbox`` ((time sent, frame))."""

    def __init__(self, lookahead=True):
        self.lookahead = lookahead          # False: one call per step, for everything due (the twin's batches)
        self.outbox: list[tuple[float, bytes]] = []
        self.got: list[tuple[float, bytes]] = []
        self.boots: list[float] = []
        self.steps: list[float] = []

    def advance_to(self, t_s, bytes_at, next_s):
        self.steps.append(t_s)
        if not self.lookahead:
            data = bytes_at(t_s)
            if data:
                self.got.append((t_s, data))
            return
        while (t := next_s()) is not None and t <= t_s:
            data = bytes_at(t)
            if not data:                    # announced but not handed over: the transport is wrong
                break
            self.got.append((t, data))

    def boot(self, t_s):
        self.boots.append(t_s)


def line(baud=115200.0, delay_s=0.0, seed=0, lookahead=True):
    clock = VirtualClock()
    fw = StubFirmware(lookahead)
    return SimTransport(fw, clock, baud=baud, delay_s=delay_s, seed=seed), fw, clock


BYTE_S = 10 / 115200          # 8N1: ten bit times a byte


def test_host_bytes_reach_the_device_after_their_time_on_the_wire_plus_the_delay_one_write_after_another():
    tp, fw, clock = line(delay_s=0.004)
    clock.advance(1.0)
    assert tp.write(b"\x01" * 10) == 10
    assert tp.write(b"\x02" * 5) == 5                  # queued behind the first on the line
    clock.advance(0.1)
    tp.sync()
    assert [d for _, d in fw.got] == [b"\x01" * 10, b"\x02" * 5]
    assert fw.got[0][0] == pytest.approx(1.0 + 10 * BYTE_S + 0.004, abs=1e-12)
    assert fw.got[1][0] == pytest.approx(1.0 + 15 * BYTE_S + 0.004, abs=1e-12)
    assert tp.bytes_to_device == 15 and fw.steps[-1] == clock.now()
    clock.advance(1.0)                                 # an idle line: the next write starts at once
    tp.write(b"\x03")
    clock.advance(0.1)
    tp.sync()
    assert fw.got[2][0] == pytest.approx(2.1 + BYTE_S + 0.004, abs=1e-12)


def test_device_frames_reach_the_host_after_their_time_on_the_wire_and_not_before():
    tp, fw, clock = line(baud=10240.0, delay_s=1 / 256)   # a byte in 1/1024 s: every time below is exact
    fw.outbox += [(0.0, b"\x05" * 8), (0.001, b"\x06" * 4), (0.002, b"\x07" * 2)]
    tp.sync()
    assert fw.outbox == [] and tp.read_timed() == []
    first = 8 / 1024 + 1 / 256                         # 8 bytes on the wire, then the delay
    clock.advance(first - 1 / 1024)
    assert tp.read_timed() == []
    clock.advance(1 / 1024)                            # due exactly now
    assert tp.read_timed() == [(first, b"\x05" * 8)]
    clock.advance(4 / 1024)
    assert tp.read_timed() == [(12 / 1024 + 1 / 256, b"\x06" * 4)]   # queued behind the first on the line
    clock.advance(1.0)
    assert tp.read(100) == b"\x07" * 2 and tp.bytes_to_host == 14
    fw.outbox += [(clock.now(), b"\x01\x00"), (clock.now(), b"\x02\x00")]
    tp.sync()
    clock.advance(0.1)
    assert tp.read(100) == b"\x01\x00\x02\x00"


def test_the_default_line_is_115200_baud_without_delay():
    tp = SimTransport(StubFirmware(), VirtualClock())
    assert tp.byte_s == 10 / 115200 and tp.delay_s == 0.0


def test_bytes_due_together_reach_the_device_as_they_were_written():
    tp, fw, clock = line(lookahead=False)
    tp.write(b"\x01\x02")
    tp.write(b"\x03")
    clock.advance(0.1)
    tp.sync()
    assert fw.got == [(0.1, b"\x01\x02\x03")]


def test_a_frame_sent_after_the_line_went_idle_starts_when_it_was_sent():
    tp, fw, clock = line()
    clock.advance(0.5)
    fw.outbox.append((0.3, b"\x07" * 3))
    tp.sync()
    clock.advance(0.001)
    assert [(round(t, 9), d) for t, d in tp.read_timed()] == [(round(0.3 + 3 * BYTE_S, 9), b"\x07" * 3)]


def frames_after(tp, fw, clock, frames):
    fw.outbox += [(clock.now(), f) for f in frames]
    tp.sync()
    clock.advance(0.1)
    return [d for _, d in tp.read_timed()]


FRAMES = [bytes([0xF0 | k]) * 12 + b"\x00" for k in range(1, 6)]   # bytes of many bits: only an XOR flips one


def test_drop_next_loses_exactly_that_many_frames():
    tp, fw, clock = line()
    tp.drop_next(2)
    assert frames_after(tp, fw, clock, FRAMES) == FRAMES[2:]


def test_corrupt_next_flips_one_bit_in_each_of_that_many_frames_never_the_delimiter():
    tp, fw, clock = line(seed=5)
    tp.corrupt_next(2)
    got = frames_after(tp, fw, clock, FRAMES)
    assert got[2:] == FRAMES[2:]
    for sent, recv in zip(FRAMES[:2], got[:2]):
        assert len(recv) == len(sent) and recv[-1] == 0
        assert sum(bin(a ^ b).count("1") for a, b in zip(sent, recv)) == 1
    flips = set()
    for seed in range(40):                             # the bit and the byte are random: every byte but the last
        tp, fw, clock = line(seed=seed)
        tp.corrupt_next(1)
        recv = frames_after(tp, fw, clock, FRAMES[:1])[0]
        flips |= {i for i, (a, b) in enumerate(zip(FRAMES[0], recv)) if a != b}
    assert flips == set(range(12))


def test_truncate_next_keeps_the_first_half_and_the_delimiter():
    tp, fw, clock = line()
    tp.truncate_next(1)
    got = frames_after(tp, fw, clock, FRAMES[:2] + [b"\x09\x00"])
    assert got == [FRAMES[0][:6] + b"\x00", FRAMES[1], b"\x09\x00"]
    tp.truncate_next(1)
    assert frames_after(tp, fw, clock, [b"\x09\x00"]) == [b"\x09\x00"]     # never less than one byte


@pytest.mark.parametrize("inject", ["drop_next", "corrupt_next", "truncate_next"])
def test_faults_asked_for_again_add_up_and_one_is_the_default(inject):
    tp, fw, clock = line()
    getattr(tp, inject)()
    getattr(tp, inject)(2)
    got = frames_after(tp, fw, clock, FRAMES)
    assert got[-2:] == FRAMES[3:] and (len(got) == 2 if inject == "drop_next" else got[:3] != FRAMES[:3])
    assert all(g != f for g, f in zip(got[:3], FRAMES[:3])) or inject == "drop_next"


def test_faults_queued_together_hit_frames_in_turn():
    tp, fw, clock = line()
    tp.drop_next(1)
    tp.corrupt_next(1)
    tp.truncate_next(1)
    got = frames_after(tp, fw, clock, FRAMES)
    assert got[0] != FRAMES[1] and len(got[0]) == len(FRAMES[1])   # the second frame corrupted
    assert got[1] == FRAMES[2][:6] + b"\x00" and got[2:] == FRAMES[3:]


def test_a_silenced_device_sends_nothing_until_the_silence_ends():
    tp, fw, clock = line()
    clock.advance(1.0)
    tp.silence(0.2)
    fw.outbox += [(1.0, b"\x01\x00"), (1.199, b"\x02\x00"), (1.2, b"\x03\x00")]
    tp.sync()
    clock.advance(0.3)
    assert [d for _, d in tp.read_timed()] == [b"\x03\x00"]


def test_lost_host_writes_still_count_as_written():
    tp, fw, clock = line()
    tp.drop_host_next()
    tp.drop_host_next(2)
    for k in range(4):
        assert tp.write(bytes([k + 1]) * 4) == 4
    clock.advance(0.1)
    tp.sync()
    assert [d for _, d in fw.got] == [b"\x04" * 4] and tp.bytes_to_device == 16


def test_garbage_is_on_the_line_at_once():
    tp, fw, clock = line()
    clock.advance(0.25)
    tp.inject_garbage(bytearray(b"\xa5\x13"))
    assert tp.read_timed() == [(0.25, b"\xa5\x13")]


def test_a_vanished_port_fails_every_call_loses_what_was_in_flight_and_comes_back():
    tp, fw, clock = line()
    tp.write(b"\x01" * 4)
    fw.outbox.append((0.0, b"\x02\x00"))
    tp.sync()
    tp.vanish()
    for call in (tp.read_timed, lambda: tp.write(b"\x03"), tp.open, lambda: tp.read(1)):
        with pytest.raises(serial.SerialException, match="^sim port vanished$"):
            call()
    fw.outbox.append((0.0, b"\x04\x00"))               # sent while gone: lost
    clock.advance(0.1)
    tp.reappear()
    tp.open()
    assert tp.is_open and tp.read_timed() == [] and fw.got == []
    fw.outbox.append((clock.now(), b"\x05\x00"))
    clock.advance(0.1)
    assert [d for _, d in tp.read_timed()] == [b"\x05\x00"]


def test_a_closed_port_fails_reads_and_writes_until_opened():
    tp, fw, clock = line()
    tp.close()
    assert tp.is_open is False
    for call in (tp.read_timed, lambda: tp.write(b"\x03")):
        with pytest.raises(serial.SerialException, match="^sim port is closed$"):
            call()
    tp.open()
    assert tp.write(b"\x03") == 1 and tp.read_timed() == []


def test_flushing_the_input_drops_what_has_arrived_and_what_is_on_its_way():
    tp, fw, clock = line()
    fw.outbox.append((0.0, b"\x01\x00"))
    clock.advance(0.01)
    tp.reset_input_buffer()
    clock.advance(0.1)
    assert tp.read_timed() == []


def test_a_firmware_reset_boots_the_twin_at_the_present_time_after_running_it_up_to_it():
    tp, fw, clock = line()
    clock.advance(0.75)
    tp.reset_firmware()
    assert fw.boots == [0.75] and fw.steps[-1] == 0.75


# --- the real twin behind it ---------------------------------------------------------------------------------------

def test_the_actuator_takes_the_line_options_from_its_url():
    act = open_actuator("sim://?baud=9600&delay_ms=5&seed=3", clock=VirtualClock())
    assert act.transport.byte_s == 10 / 9600 and act.transport.delay_s == 0.005
    assert act.transport._rng.random() == __import__("random").Random(3).random()


def test_the_true_position_is_the_plants_rod_run_up_to_now():
    clock = VirtualClock()
    act = open_actuator("sim://?start_mm=5", clock=clock)
    act.connect()
    act.start_move(20.0, 10.0)
    clock.advance(0.2)                                  # no I/O: true_position_mm runs the twin itself
    assert act.true_position_mm() == act.plant.rod_um / 1000.0 and act.true_position_mm() > 5.5


def test_the_led_ahead_of_the_twin_is_the_documented_code_and_dark_before_boot():
    clock = VirtualClock(start=10.0)
    act = open_actuator("sim://", clock=clock)
    act.connect()
    assert act.device_time(12.5) == 12.5 - act.firmware.t_boot_s
    covered = act.firmware.t_s - act.firmware.t_boot_s
    ahead = [covered + 0.001 + k * 0.047 for k in range(40)]
    assert [act.led_state(t) for t in ahead] == [bool(level_at(t)) for t in ahead]
    assert math.isclose(act.device_time(act.firmware.t_boot_s), 0.0)
    fw = act.firmware
    while len(fw.led_pin) < 6 or fw.led_pin[-1][1] != 1:     # run on until the pin has just gone on
        clock.advance(1 / 1024)                                # binary steps: the pin's times stay in order
        act.poll()
    boot = fw.t_boot_s
    pin = fw.led_pin
    assert pin[0] == (boot, 1)                                 # on at boot: the code's first bit
    for (t, level), (t_next, _) in zip(pin, pin[1:]):
        for x in (t - boot + 1e-4, t_next - boot - 1e-4):
            assert act.led_state(x) is bool(level)
    assert act.led_state(-0.5) is False                        # before the boot: dark
    t_on = pin[-1][0]
    clock.advance(1 / 2048)
    act.transport.reset_firmware()                             # the pin was on: a reset leaves it dark
    assert act.led_state(t_on + 1e-4 - fw.t_boot_s) is False   # after that edge, before the new boot


def test_the_actuator_defaults_to_the_plain_twin_and_passes_the_drivers_options_on():
    from rig.hardware import MonotonicClock
    from rig.sim._actuator import SimActuator
    act = SimActuator(clock=VirtualClock())
    assert act.source == "sim://" and act.plant is act.firmware.plant
    act = SimActuator("sim://", clock=MonotonicClock(), threaded=False)   # real time, but no reader thread
    try:
        act.connect()
        assert act._thread is None and act.link_problem is None
    finally:
        act.close()


def test_where_the_twin_has_run_the_led_is_its_recorded_pin_not_the_code():
    clock = VirtualClock(start=10.0)
    act = open_actuator("sim://", clock=clock)
    act.connect()
    fw = act.firmware
    boot, covered = fw.t_boot_s, fw.t_s
    fw.led_pin = [(boot - 1e-9, 0), (boot + 0.002, 1), (boot + 0.004, 0)]   # a pin that is not the code
    assert [act.led_state(t) for t in (0.001, 0.003, 0.005)] == [False, True, False]
    fw.led_pin = [(boot - 1e-9, 1)]                  # an edge that just counts as this boot's
    t_end = covered - boot
    assert t_end + boot == covered and act.led_state(t_end) is True          # up to where it has run: the pin
    fw.led_pin = [(boot - 1e-9, 0)]
    assert act.led_state(t_end) is False and act.led_state(0.001) is False
