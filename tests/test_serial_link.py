"""SerialActuator against a scripted far end (tests/_fake_port.py) on a virtual clock: the exact wire traffic, the
timing bounds of docs/protocol.md (ACK timeout and retries, 100 ms heartbeats, 250 ms link loss, 3 s EEPROM grace,
0.5 s reopen), what each failure of the port does, and the operator's messages and log lines.

The reader-thread tests drive the thread on a VirtualClock: the test moves the clock and waits (with a generous
real-time cap) for the thread to have made passes; nothing is asserted about how long anything took.
"""

from __future__ import annotations

import logging
import threading
import time

import pytest
import serial

from _fake_port import FakePort, FakeTimedPort
from rig.errors import ActuatorFault, DeviceTimeout, DeviceUnavailable, ProtocolError
from rig.hardware import Command, Event, HostEvent, OutOfRangeError, State, VirtualClock
from rig.hardware._messages import CAL_MAX_POINTS, DeviceInfo, pack, unpack
from rig.hardware._protocol_codes import PROTOCOL_VERSION, Message, Status
from rig.hardware._serial_actuator import SerialActuator

LOGGER = "rig.hardware._serial_actuator"


def fake(timed=False, threaded=False, **device):
    clock = VirtualClock()
    port = (FakeTimedPort if timed else FakePort)(clock)
    for key, value in device.items():
        setattr(port.device, key, value)
    act = SerialActuator(port, "fake://", clock=clock, threaded=threaded)
    return act, port, port.device, clock


def connected(**kw):
    act, port, dev, clock = fake(**kw)
    act.connect()
    return act, port, dev, clock


def step(act, clock, seconds, dt=0.01):
    out = []
    for _ in range(round(seconds / dt)):
        clock.sleep(dt)
        out += act.poll()
    return out


def commands(port, since=0):
    return [Command(f.type) for f in port.sent_frames()[since:] if f.type < 0x80]


def messages(caplog, level=logging.DEBUG):
    return [r.getMessage() for r in caplog.records if r.name == LOGGER and r.levelno == level]


# --- the wire: sequence numbers, payloads, retries ------------------------------------------------------------------

def test_every_host_frame_heartbeats_included_carries_the_next_sequence_number():
    act, port, dev, clock = connected()
    act.set_limits(2.0, 40.0, 12.0)
    step(act, clock, 0.5)                                    # heartbeats between the commands
    act.stop()
    seqs = [f.seq for f in port.sent_frames()]
    assert Command.HEARTBEAT in commands(port) and len(seqs) >= 8
    assert all((b - a) & 0xFF == 1 for a, b in zip(seqs, seqs[1:]))


def test_commands_carry_the_requested_numbers_in_micrometres():
    act, port, dev, clock = connected()
    act.set_limits(2.5, 40.25, 12.5)
    act.start_move(10.5, 5.25)
    act.start_move(20.0)                                     # no speed: the speed limit just set
    act.move_to(12.0, 4.0, wait=False)
    got = [(c, unpack(c, p)) for c, _, p in dev.got if c in (Command.SET_LIMITS, Command.MOVE)]
    assert got == [(Command.SET_LIMITS, (2500, 40250, 12500)), (Command.MOVE, (10500, 5250)),
                   (Command.MOVE, (20000, 12500)), (Command.MOVE, (12000, 4000))]


def test_move_to_without_a_speed_goes_at_the_speed_limit():
    act, port, dev, clock = connected()
    assert act.move_to(30.0, wait=False) == 5.0              # returns the present position
    assert unpack(Command.MOVE, dev.sent(Command.MOVE)[-1][2]) == (30000, 15000)


def test_an_unanswered_command_is_sent_retries_plus_one_times_under_one_seq_then_times_out(caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    act, port, dev, clock = connected(period_s=0.02)         # telemetry keeps the link up (no heartbeats meanwhile)
    dev.mute.add(Command.MOVE)
    t0 = clock.now()
    with pytest.raises(DeviceTimeout) as err:
        act.start_move(10.0, 5.0)
    assert str(err.value) == ("no ACK to MOVE from fake:// after 4 tries (100 ms each); is the device powered and on "
                              "this port?")
    moves = dev.sent(Command.MOVE)
    assert len(moves) == 4 and len({seq for _, seq, _ in moves}) == 1
    assert 0.4 <= clock.now() - t0 < 0.45                    # four ACK timeouts of 100 ms on the device's clock
    assert act.stats["retries"] == 3 and act.stats["timeouts"] == 1
    assert messages(caplog, logging.INFO) == [f"fake://: no ACK to MOVE yet, retry {i} of 3" for i in (1, 2, 3)]
    assert messages(caplog, logging.WARNING) == ["fake://: no ACK to MOVE after 4 tries"]
    act.retries, act.ack_timeout_s = 0, 0.05
    with pytest.raises(DeviceTimeout, match=r"after 1 tries \(50 ms each\)"):
        act.start_move(10.0, 5.0)
    assert len(dev.sent(Command.MOVE)) == 5 and act.stats["timeouts"] == 2


def test_an_ack_that_comes_after_a_retry_is_taken_and_the_extra_one_counted_as_unexpected(caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    act, port, dev, clock = connected()
    dev.reply_s = 0.15                                       # each ACK 150 ms late: after the first retry
    act.stop()
    assert act.stats["retries"] == 1
    step(act, clock, 0.1)                                    # the second ACK (of the retry) comes in
    assert act.stats["unexpected_acks"] == 1
    assert f"fake://: unexpected ACK of {int(Command.STOP)} seq {dev.got[-2][1]}" in messages(caplog)


def test_acks_nobody_waits_for_count_as_unexpected_but_heartbeat_acks_do_not():
    act, port, dev, clock = connected()
    step(act, clock, 0.5)                                    # heartbeats, each acknowledged
    assert act.stats["unexpected_acks"] == 0 and act.stats["frames_tx"] >= 5
    for n in (1, 2):
        dev.send(Message.ACK, pack(Message.ACK, 200, Command.MOVE, Status.OK))
        act.poll()
        assert act.stats["unexpected_acks"] == n


def test_a_refusal_names_the_command_and_its_fields():
    act, port, dev, clock = connected()
    dev.refuse[Command.MOVE] = Status.OUT_OF_RANGE
    with pytest.raises(OutOfRangeError, match=r"^device refused MOVE\(10000, 5000\): OUT_OF_RANGE \("):
        act.start_move(10.0, 5.0)


# --- the handshake --------------------------------------------------------------------------------------------------

def test_the_handshake_reads_the_devices_name_version_and_build():
    act, port, dev, clock = fake(build=4242)
    assert act.link_problem is None
    info = act.connect()
    assert info == DeviceInfo("fake_actuator", PROTOCOL_VERSION, 4242, "fake://", False, 0) == act.info
    assert commands(port) == [Command.HELLO, Command.STATUS]


@pytest.mark.parametrize("late_s, ok", [(0.18, True), (0.22, False)])
def test_the_hello_reply_may_come_up_to_two_ack_timeouts_after_its_ack(late_s, ok):
    act, port, dev, clock = fake(hello_s=late_s)
    if ok:
        assert act.connect().protocol == PROTOCOL_VERSION
        return
    with pytest.raises(ProtocolError) as err:
        act.connect()
    assert str(err.value) == ("device on fake:// acknowledged HELLO but sent no HELLO reply; is it running "
                              "rig_actuator firmware?")


@pytest.mark.parametrize("late_s, ok", [(0.18, True), (0.22, False)])
def test_the_telemetry_asked_for_may_come_up_to_two_ack_timeouts_after_its_ack(late_s, ok):
    act, port, dev, clock = connected()
    dev.telemetry_s, dev.position_um = late_s, 7000
    if ok:
        assert act.status(fresh=True).position_mm == 7.0
        return
    with pytest.raises(DeviceTimeout) as err:
        act.status(fresh=True)
    assert str(err.value) == "device on fake:// acknowledged STATUS but sent no telemetry"


def test_another_protocol_version_is_refused_naming_both():
    act, port, dev, clock = fake(protocol=7)
    with pytest.raises(ProtocolError) as err:
        act.connect()
    assert str(err.value) == (f"device on fake:// speaks protocol version 7, this host speaks {PROTOCOL_VERSION}; "
                              "flash matching firmware (make -C firmware) or update the rig package")


def test_bytes_from_before_the_handshake_are_flushed_a_stale_hello_does_not_count():
    act, port, dev, clock = fake(hello_s=0.05)
    dev.protocol = 7
    dev.hello()                                  # a HELLO of another firmware, still in the input buffer
    dev.protocol = PROTOCOL_VERSION
    assert act.connect().protocol == PROTOCOL_VERSION and port.calls["reset_input_buffer"] == 1


def test_connect_keeps_asking_for_its_timeout_then_gives_up():
    act, port, dev, clock = fake(silent=True)
    with pytest.raises(DeviceTimeout):
        act.connect()
    # the default timeout is 3 s: tries of 4 × 100 ms until it has passed
    assert 3.0 <= clock.now() < 3.0 + 0.41 and len(dev.sent(Command.HELLO)) == 4 * 8
    act, port, dev, clock = fake(silent=True)
    with pytest.raises(DeviceTimeout):
        act.connect(timeout_s=0.5)
    assert len(dev.sent(Command.HELLO)) == 8


def test_a_driver_on_the_virtual_clock_has_no_thread_and_a_non_blocking_port():
    before = {t.name for t in threading.enumerate()}
    act, port, dev, clock = connected()
    assert port.timeout == 0 and {t.name for t in threading.enumerate()} == before
    timed = FakeTimedPort(clock)
    SerialActuator(timed, "fake://", clock=clock)
    assert timed.timeout is None                             # a timed port is left alone


# --- telemetry and events -------------------------------------------------------------------------------------------

def test_status_returns_the_latest_telemetry_read_now_and_asks_only_when_told():
    act, port, dev, clock = connected()
    n = len(dev.sent(Command.STATUS))
    dev.position_um = 8000
    dev.telemetry()                                          # unsolicited (the periodic stream)
    assert act.status().position_mm == 8.0                   # read by status() itself, no poll needed
    assert len(dev.sent(Command.STATUS)) == n
    dev.position_um = 9000
    assert act.status(fresh=True).position_mm == 9.0 and len(dev.sent(Command.STATUS)) == n + 1


def test_frames_are_counted_once_each_and_events_keep_their_arrival_time():
    act, port, dev, clock = connected()
    assert act.stats["frames_rx"] == dev.n_sent == 4         # ACK, HELLO, ACK, TELEMETRY
    clock.sleep(0.005)
    dev.event(Event.REACHED)
    events = act.events()
    assert [(e.event, e.t_host_s) for e in events] == [(Event.REACHED, clock.now())]
    assert act.stats["frames_rx"] == dev.n_sent


def test_led_edges_are_read_by_led_edges_itself_and_none_after_close():
    act, port, dev, clock = connected()
    dev.event(Event.LED_ON)
    assert [e.event for e in act.led_edges()] == [Event.LED_ON]
    act.close()
    act.poll()                                           # what close() itself read
    reads = port.calls["read"]
    dev.event(Event.LED_OFF)
    assert act.led_edges() == [] and act.poll() == [] and act.events() == []
    assert port.calls["read"] == reads                       # a closed driver does no I/O


def test_nothing_is_written_or_read_as_a_heartbeat_before_connect():
    act, port, dev, clock = fake()
    dev.telemetry()                                          # a device talking before the handshake
    for _ in range(5):
        clock.sleep(0.1)
        act.poll()
    assert port.writes == []


def test_unknown_and_malformed_frames_are_counted_and_logged_and_ignored(caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    act, port, dev, clock = connected()
    dev.send(0x99, b"\x01")
    act.poll()
    assert act.stats["bad_payloads"] == 1 and "fake://: frame of unknown type 153 ignored" in messages(caplog)
    dev.send(0x98, b"")
    act.poll()
    assert act.stats["bad_payloads"] == 2
    dev.send(Message.TELEMETRY, b"\x01\x02")
    act.poll()
    assert act.stats["bad_payloads"] == 3
    assert ("fake://: bad payload ignored (message 0x82 has 2 payload bytes, expected 18)" in messages(caplog))
    dev.send(Message.EVENT, b"")
    act.poll()
    assert act.stats["bad_payloads"] == 4 and act.link_problem is None


def test_sequence_gaps_are_counted_and_logged(caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    act, port, dev, clock = connected()
    dev.seq = (dev.seq + 3) & 0xFF                          # three frames lost on the way
    dev.telemetry()
    act.poll()
    assert act.stats["seq_gaps"] == 3 and f"fake://: 3 frame(s) lost before seq {dev.seq - 1}" in messages(caplog)


# --- settling ----------------------------------------------------------------------------------------------------------

def _settle(act, dev, frames, target=10.0, **kw):
    act.start_move(target, 5.0)
    for state, pos_um, tgt_um in frames:
        dev.telemetry(state=state) if pos_um is None else None
        dev.position_um, dev.target_um = pos_um, tgt_um
        dev.telemetry(state=state)
    return act.wait_until_settled(timeout_s=0.3, **kw)


def test_settled_takes_two_holding_frames_at_the_target_and_not_moving_ones():
    act, port, dev, clock = connected()
    with pytest.raises(DeviceTimeout):
        _settle(act, dev, [(State.MOVING, 10000, 10000)] * 3)
    act, port, dev, clock = connected()
    assert _settle(act, dev, [(State.HOLDING, 10000, 10000)] * 2) == 10.0


def test_settled_needs_the_devices_target_to_be_ours():
    act, port, dev, clock = connected()
    with pytest.raises(DeviceTimeout):
        _settle(act, dev, [(State.HOLDING, 10000, 10500)] * 2)


def test_the_settle_tolerance_is_inclusive_and_a_tenth_by_default():
    act, port, dev, clock = connected()
    assert _settle(act, dev, [(State.HOLDING, 10500, 10000)] * 2, tolerance_mm=0.5) == 10.5
    act, port, dev, clock = connected()
    with pytest.raises(DeviceTimeout):
        _settle(act, dev, [(State.HOLDING, 10500, 10000)] * 2)


@pytest.mark.parametrize("state, faults, text", [
    (State.ESTOP, 0, "actuator ESTOP at 6.000 mm on the way to 10 mm (faults none); remove the cause, then "
                     "clear_fault()"),
    (State.FAULT, 0x05, "actuator FAULT at 6.000 mm on the way to 10 mm (faults STALL|LIMIT); remove the cause, "
                        "then clear_fault()"),
    (State.IDLE, 0, "actuator stopped (IDLE) at 6.000 mm before reaching 10 mm")])
def test_a_fault_or_a_stop_on_the_way_is_an_actuator_fault_saying_where(state, faults, text):
    act, port, dev, clock = connected()
    act.start_move(10.0, 5.0)
    dev.send(Message.TELEMETRY, pack(Message.TELEMETRY, dev.t_ms(), 6000, 10000, 0, state, faults, 8000))
    with pytest.raises(ActuatorFault) as err:
        act.wait_until_settled(timeout_s=1.0)
    assert str(err.value) == text


def test_waiting_without_a_move_names_what_to_call():
    act, port, dev, clock = connected()
    with pytest.raises(ProtocolError) as err:
        act.wait_until_settled()
    assert str(err.value) == "wait_until_settled: no move started; call start_move or home first"


def test_the_default_settle_timeouts(monkeypatch):
    act, port, dev, clock = connected()
    act.start_move(10.0, 5.0)
    t0 = clock.now()
    with pytest.raises(DeviceTimeout, match=r"^move to 10 mm not settled within 30 s \(at 5.000 mm, state IDLE\)"):
        act.wait_until_settled()
    assert 30.0 <= clock.now() - t0 < 30.01
    assert commands(port)[-1] == Command.STOP                 # told to stop
    asked = []
    monkeypatch.setattr(act, "wait_until_settled", lambda **kw: asked.append(kw))
    act.home()
    act.home(timeout_s=4.0)
    assert asked == [{"timeout_s": 30.0}, {"timeout_s": 4.0}]


def test_move_to_waits_one_and_a_half_times_the_travel_time_plus_two_seconds():
    act, port, dev, clock = connected()                      # the device reports 5 mm and never settles
    with pytest.raises(DeviceTimeout, match=r"^move to 10 mm not settled within 3.5 s "):
        act.move_to(10.0, 5.0)                               # 5 mm at 5 mm/s: 1 s × 1.5 + 2
    with pytest.raises(DeviceTimeout, match=r"^move to 35 mm not settled within 5 s "):
        act.move_to(35.0)                                    # at the speed limit, 15 mm/s: 2 s × 1.5 + 2
    dev.reboot()
    act.poll()                                               # a reset: nothing known about the position
    with pytest.raises(DeviceTimeout, match=r"^move to 10 mm not settled within 4.7 s "):
        act.move_to(10.0, 5.0)                               # from the soft minimum, 1 mm: 9 / 5 × 1.5 + 2


# --- open-loop pulses --------------------------------------------------------------------------------------------------

def test_open_loop_arguments_are_named_when_refused():
    act, port, dev, clock = connected()
    for args, text in [((256, 100), "duty=256 must be <= 255"), ((-256, 100), "duty=-256 must be >= -255"),
                       ((50, 0), "duration_ms=0 must be >= 1"), ((50, 65536), "duration_ms=65536 must be <= 65535")]:
        with pytest.raises(OutOfRangeError) as err:
            act.open_loop(*args)
        assert str(err.value) == text
    act.open_loop(255, 1, wait=False)
    act.open_loop(-255, 65535, pass_limits=True, wait=False)
    assert [unpack(c, p) for c, _, p in dev.sent(Command.OPEN_LOOP)] == [(255, 1, 0), (-255, 65535, 1)]


def test_an_open_loop_pulse_ends_at_its_end_event_not_at_another_event():
    act, port, dev, clock = connected()
    dev.event(Event.REACHED, delay_s=0.05)                  # after the pulse started: not its end
    dev.event(Event.PULSE_DONE, delay_s=0.2)
    event, tel = act.open_loop(80, 200)
    assert event.event == Event.PULSE_DONE


def test_an_open_loop_pulse_whose_end_never_comes_is_stopped_after_its_duration_and_a_second():
    act, port, dev, clock = connected()
    dev.event(Event.PULSE_DONE, delay_s=1.5)                  # too late for a 200 ms pulse
    t0 = clock.now()
    with pytest.raises(DeviceTimeout) as err:
        act.open_loop(80, 200)
    assert str(err.value) == "open-loop pulse of 200 ms did not end within 1.2 s; told to stop"
    assert 1.2 <= clock.now() - t0 < 1.21 and commands(port)[-1] == Command.STOP


def test_a_link_loss_during_a_pulse_ends_the_wait_at_once():
    act, port, dev, clock = connected()
    receive = dev.receive

    def acknowledge_then_fall_silent(frame):
        receive(frame)
        if frame.type == Command.OPEN_LOOP:
            dev.silent = True

    dev.receive = acknowledge_then_fall_silent
    t0 = clock.now()
    with pytest.raises(DeviceUnavailable, match="link lost"):
        act.open_loop(80, 2000)
    assert clock.now() - t0 < 0.3                              # not the pulse's 3 s


# --- settings ---------------------------------------------------------------------------------------------------------

def test_settings_are_checked_naming_the_setting_and_their_bounds_are_accepted():
    act, port, dev, clock = connected()
    for call, text in [(lambda: act.set_watchdog(49), "watchdog ms=49 must be >= 50"),
                       (lambda: act.set_watchdog(5001), "watchdog ms=5001 must be <= 5000"),
                       (lambda: act.set_telemetry(9), "telemetry period ms=9 must be >= 10"),
                       (lambda: act.set_telemetry(1001), "telemetry period ms=1001 must be <= 1000"),
                       (lambda: act.set_gains(-1, 0, 0), "kp=-1 must be >= 0"),
                       (lambda: act.set_gains(0, -1, 0), "ki=-1 must be >= 0"),
                       (lambda: act.set_gains(0, 0, -1), "kd=-1 must be >= 0")]:
        with pytest.raises(OutOfRangeError) as err:
            call()
        assert str(err.value) == text
    for ms in (50, 5000):
        act.set_watchdog(ms)
    for ms in (10, 1000):
        act.set_telemetry(ms)
    assert [unpack(c, p) for c, _, p in dev.got if c in (Command.SET_WATCHDOG, Command.SET_TELEMETRY)] == \
        [(50,), (5000,), (10,), (1000,)]


def test_a_calibration_goes_out_in_micrometres_padded_with_zeros_and_its_bounds_are_accepted():
    act, port, dev, clock = connected()
    act.set_calibration([(0, 0.0), (0xFFFF, 50.0)])
    act.set_calibration([(100 * i, 1.25 * i) for i in range(CAL_MAX_POINTS)])
    first, full = (unpack(c, p) for c, _, p in dev.sent(Command.SET_CALIBRATION))
    assert first == (2, 0, 0, 0xFFFF, 50000) + (0, 0) * (CAL_MAX_POINTS - 2)
    assert full == (CAL_MAX_POINTS,) + tuple(v for i in range(CAL_MAX_POINTS) for v in (100 * i, 1250 * i))
    assert act.info == DeviceInfo("fake_actuator", PROTOCOL_VERSION, 7, "fake://", True, CAL_MAX_POINTS)
    for bad, text in [((0x10000, 5.0), "calibration point (65536, 5 mm) is out of range"),
                      ((-1, 5.0), "calibration point (-1, 5 mm) is out of range"),
                      ((10, 50.001), "calibration point (10, 50.001 mm) is out of range"),
                      ((10, -0.001), "calibration point (10, -0.001 mm) is out of range")]:
        with pytest.raises(OutOfRangeError) as err:
            act.set_calibration([bad, (0x8000, 25.0)])
        assert str(err.value) == text


def test_the_eeprom_write_gets_a_second_for_its_ack_and_three_of_link_silence():
    act, port, dev, clock = connected()
    dev.reply_s = 1.5                                  # the first ACK comes after the 1 s timeout: one retry
    act.set_calibration([(100, 1.0), (8000, 24.0)])
    assert act.stats["retries"] == 1 and act.link_problem is None and act.ack_timeout_s == 0.1
    dev.reply_s = 2.9                                  # three retries later: still within the EEPROM's grace
    act.set_calibration([(100, 1.0), (8000, 24.0)])
    assert act.stats["retries"] == 3 and act.stats["link_losses"] == 0 and act.link_problem is None


# --- link loss, its boundary, and what the heartbeats do -----------------------------------------------------------

def test_the_link_is_lost_after_more_than_250_ms_without_a_frame(caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    act, port, dev, clock = connected()
    dev.silent = True
    clock.advance(0.125)
    act.poll()
    clock.advance(0.125)
    act.poll()
    assert act.link_problem is None                     # exactly 250 ms: not yet
    clock.advance(0.125)
    act.poll()
    assert act.link_problem == "link lost: no valid frame for 250 ms" and act.stats["link_losses"] == 1
    assert messages(caplog, logging.WARNING) == ["fake://: link lost: no valid frame for 250 ms"]
    assert [e for e in act.events() if isinstance(e, HostEvent)] == \
        [HostEvent("link_lost", "link lost: no valid frame for 250 ms", 0.375)]
    dev.silent = False
    clock.advance(0.01)
    dev.telemetry()
    act.poll()
    assert act.stats["link_restores"] == 1 and act.link_problem == "link lost: no valid frame for 250 ms"
    assert act.events() == [HostEvent("link_restored", "valid frames again; re-checking the device", 0.385)]
    assert "fake://: link restored; re-checking the device" in messages(caplog, logging.INFO)
    dev.telemetry()
    act.poll()
    assert act.stats["telemetry_unverified"] == 2
    act.status()
    dev.silent = True
    step(act, clock, 0.3)
    assert act.stats["link_losses"] == 2 and act.stats["link_restores"] == 1
    dev.silent = False
    dev.telemetry()
    act.poll()
    assert act.stats["link_restores"] == 2


def test_a_link_loss_while_waiting_for_an_ack_ends_the_wait_before_the_retries_run_out():
    act, port, dev, clock = connected()
    act.ack_timeout_s = 0.2                             # four tries would take 0.8 s
    dev.silent = True
    with pytest.raises(DeviceUnavailable) as err:
        act.start_move(10.0, 5.0)
    assert str(err.value) == "actuator fake://: link lost: no valid frame for 250 ms"
    assert len(dev.sent(Command.MOVE)) == 2
    with pytest.raises(DeviceUnavailable) as err:
        act.stop()
    assert str(err.value) == ("actuator fake://: link lost: no valid frame for 250 ms; waiting for the device to come "
                              "back")


def test_bytes_waiting_at_the_port_are_a_live_link():
    act, port, dev, clock = connected()
    port.stalled = True                                 # the device talks; the reader has not got to it yet
    dev.silent = True
    dev.telemetry()
    step(act, clock, 0.5)
    assert act.link_problem is None
    port.stalled = False
    step(act, clock, 0.5)                               # read now, then silence
    assert act.link_problem.startswith("link lost")


def test_a_port_whose_byte_count_fails_is_no_sign_of_life():
    act, port, dev, clock = connected(timed=True)
    dev.silent = True
    port.fail["in_waiting"] = OSError("I/O error")
    step(act, clock, 0.3)
    assert act.link_problem.startswith("link lost")


def test_a_heartbeat_goes_out_exactly_a_heartbeat_period_after_the_last_frame():
    act, port, dev, clock = connected()
    n = len(port.writes)
    clock.advance(0.05)
    act.poll()
    assert len(port.writes) == n
    clock.advance(0.05)
    act.poll()
    assert len(port.writes) == n + 1 and commands(port)[-1] == Command.HEARTBEAT


def test_no_heartbeats_feed_a_device_that_reset_until_it_is_checked_again():
    act, port, dev, clock = connected()
    dev.reboot()
    n = len(port.writes)
    step(act, clock, 0.5)
    assert len(port.writes) == n and act.stats["resets"] == 1


def test_a_closed_driver_sends_no_heartbeat_even_from_a_last_reader_pass():
    act, port, dev, clock = connected()
    act.close()
    port.open()                                         # even if the port were still usable
    n = len(port.writes)
    clock.advance(0.5)
    act._io()                                           # what a reader thread still inside its loop would do
    assert len(port.writes) == n


# --- resets ------------------------------------------------------------------------------------------------------------

def test_a_telemetry_clock_going_back_more_than_a_millisecond_is_a_reset_and_said_so(caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    act, port, dev, clock = connected()
    for t_ms in (1000, 1000, 999):                      # a repeat, and 1 ms back (rounding): no reset
        dev.telemetry(t_ms=t_ms)
    act.poll()
    assert act.stats["resets"] == 0
    clock.advance(0.002)
    dev.telemetry(t_ms=997)
    dev.telemetry(t_ms=998)
    act.poll()
    reason = "firmware reset (device clock went back from 0.999 s to 0.997 s)"
    assert act.stats["resets"] == 1 and act.stats["telemetry_unverified"] == 2
    assert act.link_problem == reason + "; motor is off, nothing was accepted across it; re-home before moving"
    assert messages(caplog, logging.WARNING) == [f"fake://: {reason}"]
    assert act.events() == [HostEvent("reset_detected", reason, 0.002)]
    act.status()                                         # re-checked
    dev.reboot()
    act.poll()
    assert act.stats["resets"] == 2 and act.stats["telemetry_unverified"] == 2


def test_a_boot_event_is_a_reset_and_its_restarted_sequence_is_no_gap():
    act, port, dev, clock = connected()
    for _ in range(40):
        dev.telemetry()
    act.poll()
    clock.advance(0.01)
    dev.reboot()                                         # seq restarts at 0
    act.poll()
    assert act.stats["seq_gaps"] == 0 and act.stats["resets"] == 1
    events = act.events()
    assert [type(e).__name__ for e in events] == ["DeviceEvent", "HostEvent"]
    assert events[0].event == Event.BOOT and events[0].t_host_s == 0.01
    assert events[1] == HostEvent("reset_detected", "firmware reset (EVENT BOOT)", 0.01)


def test_a_command_right_after_an_unread_reset_re_checks_the_device_first():
    act, port, dev, clock = connected()
    act.set_limits(3.0, 30.0, 10.0)
    dev.reboot()                                         # not read yet
    since = len(dev.got)
    act.start_move(10.0, 5.0)
    assert [c for c, _, _ in dev.got[since:]] == [Command.HELLO, Command.SET_LIMITS, Command.STATUS, Command.MOVE]


def test_a_reset_during_the_re_check_is_not_missed_and_the_settings_end_up_on_the_device():
    act, port, dev, clock = connected()
    act.set_limits(3.0, 30.0, 10.0)
    act.set_watchdog(300)
    dev.reboot()
    act.poll()                                           # first reset seen
    receive = dev.receive

    def reboot_before_the_watchdog(frame):               # the device reboots again between two re-sent settings
        if frame.type == Command.SET_WATCHDOG and dev.got[-1][0] == Command.SET_LIMITS and not dev.rebooted:
            dev.rebooted = True
            dev.reboot()
        receive(frame)

    dev.rebooted = False
    dev.receive = reboot_before_the_watchdog
    with pytest.raises(DeviceUnavailable, match="firmware reset"):
        act.status()
    act.status()
    assert [c for c, _, _ in dev.got][-4:] == [Command.HELLO, Command.SET_LIMITS, Command.SET_WATCHDOG,
                                              Command.STATUS]
    assert act.link_problem is None


def test_estop_after_an_unchecked_reset_goes_out_before_any_re_check():
    act, port, dev, clock = connected()
    dev.reboot()
    act.poll()
    since = len(dev.got)
    with pytest.raises(DeviceUnavailable, match="firmware reset"):
        act.estop()
    assert [c for c, _, _ in dev.got[since:]] == [Command.ESTOP, Command.ESTOP]


# --- the port failing --------------------------------------------------------------------------------------------------

def test_a_failing_write_loses_the_port_and_says_why(caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    act, port, dev, clock = connected()
    port.fail["write"] = OSError("EIO")
    with pytest.raises(DeviceUnavailable) as err:
        act.stop()
    assert str(err.value) == "actuator fake://: port went away (EIO)"
    assert act.stats["port_losses"] == 1 and port.calls["close"] == 1
    assert messages(caplog, logging.WARNING) == ["fake://: port went away (EIO)"]
    assert act.events()[0] == HostEvent("port_lost", "port went away (EIO)", 0.0)


@pytest.mark.parametrize("exc", [serial.SerialException("device reports readiness to read but returned no data"),
                                 OSError("unplugged"), TypeError("closed fd")])
def test_a_failing_read_loses_the_port_and_says_why(exc):
    act, port, dev, clock = connected()
    port.fail["read"] = exc
    act.poll()
    assert act.link_problem == f"port went away ({exc})" and act.stats["port_losses"] == 1


def test_the_port_is_reopened_every_half_second_and_the_device_re_checked(caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    act, port, dev, clock = connected()
    act.set_limits(3.0, 30.0, 10.0)
    port.fail["read"] = OSError("unplugged")
    port.fail["open"] = serial.SerialException("no such device")
    act.poll()                                           # lost at t = 0
    act.poll()                                           # first try to reopen: at once
    for t in (0.25, 0.5, 0.75, 1.0):
        clock.advance(0.25)
        act.poll()
    assert port.calls["open"] == 3                       # at 0, 0.5 and 1.0 s
    assert act.stats["port_losses"] == 1 and act.stats["reopens"] == 0
    del port.fail["read"], port.fail["open"]
    clock.advance(0.5)
    dev.telemetry()                                      # the device is talking when the port comes back
    since = len(dev.got)
    tel = act.status()                                   # one call: reopened, heard, re-checked
    assert act.stats["reopens"] == 1 and act.link_problem is None and tel.state is State.IDLE
    assert [c for c, _, _ in dev.got[since:]] == [Command.HELLO, Command.SET_LIMITS, Command.STATUS]
    assert [e for e in act.events() if e.kind != "port_lost"] == [
        HostEvent("port_reopened", "port is back; re-checking the device", 1.5),
        HostEvent("link_restored", "valid frames again; re-checking the device", 1.5)]
    assert "fake://: port is back; re-checking the device" in messages(caplog, logging.INFO)
    port.fail["read"] = OSError("unplugged again")
    act.poll()
    del port.fail["read"]
    clock.advance(0.5)
    act.poll()
    assert act.stats["port_losses"] == 2 and act.stats["reopens"] == 2


# --- close -------------------------------------------------------------------------------------------------------------

def test_close_stops_then_clears_and_a_second_close_does_nothing():
    act, port, dev, clock = connected()
    assert act.closed_telemetry is None
    since = len(dev.got)
    act.close()
    assert [c for c, _, _ in dev.got[since:]] == [Command.ESTOP, Command.CLEAR_FAULT, Command.STATUS]
    assert act.closed_telemetry.state is State.IDLE and act.link_problem == "closed"
    n = len(port.writes)
    act.close()
    assert len(port.writes) == n
    for call in (act.connect, lambda: act.start_move(10.0, 5.0)):
        with pytest.raises(DeviceUnavailable) as err:
            call()
        assert str(err.value) == "actuator fake:// is closed; open it again"


def test_close_leaves_a_latched_fault_latched():
    act, port, dev, clock = connected(state=State.ESTOP)
    act.status(fresh=True)
    since = len(dev.got)
    act.close()
    assert [c for c, _, _ in dev.got[since:]] == [Command.ESTOP, Command.STATUS]


def test_close_on_a_lost_link_sends_a_blind_estop_and_says_it_could_not_confirm(caplog):
    act, port, dev, clock = connected()
    dev.silent = True
    step(act, clock, 0.3)
    assert act.link_problem.startswith("link lost")
    since = len(dev.got)
    act.close()
    assert [c for c, _, _ in dev.got[since:]] == [Command.ESTOP, Command.ESTOP]   # blind, then one try
    assert act.closed_telemetry is None
    assert messages(caplog, logging.WARNING)[-1] == ("fake://: could not confirm the stop on close: actuator fake://: "
                                                     "link lost: no valid frame for 250 ms")


def test_close_after_an_unchecked_reset_sends_a_blind_estop_too():
    act, port, dev, clock = connected()
    dev.reboot()
    act.poll()
    since = len(dev.got)
    act.close()
    assert [c for c, _, _ in dev.got[since:]] == [Command.ESTOP, Command.ESTOP]


def test_close_before_connect_sends_nothing():
    act, port, dev, clock = fake()
    act.close()
    assert port.writes == [] and act.closed_telemetry is None and port.calls["close"] == 1


def test_estop_before_connect_sends_nothing_and_says_to_connect():
    act, port, dev, clock = fake()
    with pytest.raises(ProtocolError, match="not connected; call connect"):
        act.estop()
    act.close()
    with pytest.raises(DeviceUnavailable, match="is closed"):
        act.estop()
    assert port.writes == []


# --- the reader thread (threaded=True on the virtual clock) ----------------------------------------------------------

def passes(port, n=3, cap_s=10.0):
    """Wait (real time, capped) until the reader thread has read the port n more times."""
    start = port.calls["read"]
    end = time.monotonic() + cap_s
    while port.calls["read"] < start + n:
        assert time.monotonic() < end, "the reader thread made no progress"
        time.sleep(0.001)


def in_thread(fn):
    out = {}

    def run():
        try:
            out["value"] = fn()
        except Exception as exc:  # noqa: BLE001 - handed to the test
            out["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, out


def capped(fn, cap_s=10.0):
    """fn() in a daemon thread for at most cap_s of real time: a driver that hangs (its waits are on the virtual
    clock, which only the test moves) fails the test instead of hanging the run."""
    t, out = in_thread(fn)
    t.join(cap_s)
    if t.is_alive():
        pytest.fail(f"the driver did not return within {cap_s:g} s")
    if "error" in out:
        raise out["error"]
    return out.get("value")


def threaded_connected(**kw):
    act, port, dev, clock = fake(threaded=True, **kw)
    capped(act.connect)
    return act, port, dev, clock


def close_quietly(act):
    t, _ = in_thread(act.close)
    t.join(10.0)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("timed", [False, True])
def test_a_threaded_driver_reads_in_its_named_daemon_thread_with_a_blocking_port(timed):
    act, port, dev, clock = threaded_connected(timed=timed)
    try:
        assert act._thread.name == "rig-actuator fake://" and act._thread.daemon and act._thread.is_alive()
        assert port.timeout == (None if timed else 0.005)
        assert capped(act.status).state is State.IDLE
        act.poll()
        dev.telemetry()
        passes(port)
        assert len(act.poll()) == 1
    finally:
        close_quietly(act)
    assert not act._thread.is_alive()


@pytest.mark.timeout(60)
def test_the_reader_thread_heartbeats_while_the_application_is_alive_and_stops_after_two_silent_seconds():
    act, port, dev, clock = threaded_connected()
    try:
        clock.advance(1.5)
        passes(port)
        n = len(dev.sent(Command.HEARTBEAT))
        assert n >= 1
        clock.advance(0.5)                               # the application last called 2.0 s ago: still alive
        passes(port)
        assert len(dev.sent(Command.HEARTBEAT)) == n + 1
        clock.advance(0.25)                              # 2.25 s: silent, the firmware's watchdog must see it
        passes(port)
        assert len(dev.sent(Command.HEARTBEAT)) == n + 1
        act.poll()                                       # alive again
        passes(port)
        assert len(dev.sent(Command.HEARTBEAT)) == n + 2
    finally:
        close_quietly(act)


@pytest.mark.timeout(60)
def test_a_threaded_wait_times_out_on_the_clock():
    act, port, dev, clock = threaded_connected(period_s=0.02)   # telemetry keeps the link up meanwhile
    try:
        act.ack_timeout_s = 0.05
        dev.mute.add(Command.STOP)
        t, out = in_thread(act.stop)
        for _ in range(100):
            if not t.is_alive():
                break
            clock.advance(0.01)
            time.sleep(0.02)
        t.join(10.0)
        assert isinstance(out.get("error"), DeviceTimeout), out
        assert len(dev.sent(Command.STOP)) == 4
    finally:
        close_quietly(act)


@pytest.mark.timeout(60)
def test_a_stuck_reader_thread_does_not_hide_a_dead_link_and_close_does_not_wait_for_it_forever():
    act, port, dev, clock = threaded_connected()
    try:
        dev.mute.add(Command.STATUS)
        passes(port)
        act.poll()
        port.stuck = True                                # the reader is inside read() and stays there
        assert port.in_stuck_read.wait(10.0)
        t, out = in_thread(lambda: act.status(fresh=True))
        time.sleep(0.05)
        clock.advance(0.3)                               # no frame for 300 ms
        t.join(10.0)
        assert not t.is_alive() and isinstance(out.get("error"), DeviceUnavailable), out
        assert "link lost" in str(out["error"])
        t, out = in_thread(act.poll)                     # the application's calls do not touch the port
        t.join(10.0)
        assert not t.is_alive() and out.get("value") == []
        t, _ = in_thread(act.close)
        t.join(10.0)
        assert not t.is_alive()
    finally:
        port.unstick()


@pytest.mark.timeout(60)
def test_a_wait_in_another_thread_ends_when_the_driver_is_closed():
    act, port, dev, clock = threaded_connected(state=State.MOVING)
    act.start_move(10.0, 5.0)                            # the device reports 5 mm, moving: never settles
    t, out = in_thread(lambda: act.wait_until_settled(timeout_s=5.0))
    time.sleep(0.05)
    capped(act.close)
    t.join(10.0)
    assert not t.is_alive() and str(out.get("error")) == "actuator fake:// is closed", out
    assert isinstance(out["error"], DeviceUnavailable)


@pytest.mark.timeout(60)
def test_a_reader_thread_that_meets_an_unexpected_error_reports_the_port_lost_and_lives_on():
    act, port, dev, clock = threaded_connected()
    try:
        port.fail["read"] = ValueError("driver bug")
        passes(port, 1)
        end = time.monotonic() + 10
        while act.link_problem is None and time.monotonic() < end:
            time.sleep(0.001)
        assert act.link_problem == "port went away (driver bug)" and act._thread.is_alive()
    finally:
        close_quietly(act)


class CountingClock(VirtualClock):
    def __init__(self):
        super().__init__()
        self.reads = 0

    def now(self):
        self.reads += 1
        return super().now()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("timed, down", [(True, False), (False, False), (False, True), (True, True)])
def test_the_reader_thread_pauses_when_there_is_nothing_to_read(timed, down):
    clock = CountingClock()
    port = (FakeTimedPort if timed else FakePort)(clock)
    act = SerialActuator(port, "fake://", clock=clock, threaded=True)
    capped(act.connect)
    try:
        if down:
            port.fail["read"] = OSError("unplugged")
            port.fail["open"] = OSError("no such device")
            passes(port, 1)
        time.sleep(0.05)
        n0, t0 = clock.reads, time.monotonic()
        time.sleep(0.2)
        n1, t1 = clock.reads, time.monotonic()
        # a pass reads the clock a few times and then sleeps 1 ms (or blocks in read): a spinning reader reads it
        # thousands of times in 0.2 s even on a loaded machine
        assert n1 - n0 <= 8 * ((t1 - t0) / 0.001 + 1)
    finally:
        close_quietly(act)


# --- what the twin's tests also cover, here on the exact wire ------------------------------------------------------

def test_telemetry_is_handed_out_once_stamped_with_its_arrival_and_gaps_add_up():
    act, port, dev, clock = connected()
    act.poll()
    clock.advance(0.25)
    dev.position_um = 6500
    dev.telemetry()
    dev.seq = (dev.seq + 3) & 0xFF
    dev.telemetry()
    dev.seq = (dev.seq + 2) & 0xFF
    dev.telemetry()
    got = act.poll()
    assert [(t.t_host_s, t.position_mm) for t in got] == [(0.25, 6.5)] * 3 and act.poll() == []
    assert act.stats["seq_gaps"] == 5


def test_ping_is_the_round_trip_on_the_clock_and_clear_fault_sends_its_command():
    act, port, dev, clock = connected()
    clock.advance(1.0)
    act.poll()
    dev.reply_s = 0.0375
    assert act.ping() == pytest.approx(0.0375, abs=0.0011)        # the ACK is read within a 1 ms step
    act.clear_fault()
    assert dev.got[-1][0] == Command.CLEAR_FAULT


@pytest.mark.timeout(60)
def test_on_the_real_clock_the_driver_reads_in_its_own_thread_by_default():
    from rig.hardware import MonotonicClock
    clock = MonotonicClock()
    act = SerialActuator(FakePort(clock), "fake://", clock=clock)
    try:
        capped(act.connect)
        assert act._thread is not None and act._thread.is_alive()
    finally:
        close_quietly(act)
