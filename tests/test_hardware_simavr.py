"""The host driver against the real firmware ELF running in simavr (firmware/sim/build/rig_simavr), over its pty.

Skipped when the firmware or harness is not built and CI is unset; a failure when CI is set.
"""

import json
import signal
import subprocess
import sys
import time

import pytest
import serial
from _pipes import LineReader

from rig.errors import ActuatorFault, DeviceUnavailable
from rig.hardware import Command, Event, Fault, OutOfRangeError, State, encode_frame
from rig.devices import open_actuator
from rig.hardware._serial_actuator import SerialActuator


pytestmark = [pytest.mark.simavr, pytest.mark.timeout(90)]


try:   # the firmware helper's fixtures: build once per session, start the harness, skip/fail by CI
    from fixtures_firmware import (MSG_TELEMETRY, FrameReader, build_firmware, parse_telemetry,
                                   skip_or_fail_without_toolchain, start_harness, stop_harness)
except ImportError:
    from tests.fixtures_firmware import (MSG_TELEMETRY, FrameReader, build_firmware,  # type: ignore[no-redef]
                                         parse_telemetry, skip_or_fail_without_toolchain, start_harness, stop_harness)


@pytest.fixture(scope="module")
def built():
    skip_or_fail_without_toolchain()
    build_firmware()
    return True


@pytest.fixture
def harness(built):
    proc, pty = start_harness("--start-mm", "5")
    yield proc, pty
    stop_harness(proc)


def connected(pty):
    port = serial.Serial(pty, 115200, timeout=0.005)
    act = SerialActuator(port, source=f"serial://{pty}")
    act.connect()
    return act


def test_the_handshake_reports_the_real_firmware(harness):
    _, pty = harness
    with connected(pty) as act:
        assert act.info.firmware == "rig_actuator" and act.info.protocol == 2 and act.info.build > 0
        assert act.status().state is State.IDLE


def test_a_move_settles_within_a_tenth_and_never_passes_the_soft_limit(harness):
    _, pty = harness
    with connected(pty) as act:
        act.set_limits(2.0, 15.0, 15.0)
        act.poll()
        reached = act.move_to(15.0, 10.0)
        time.sleep(0.5)
        tel = act.poll()
        assert abs(reached - 15.0) <= 0.1 and all(abs(t.position_mm - 15.0) <= 0.1 for t in tel[-10:])
        assert max(t.position_mm for t in tel) <= 15.0 + 0.1
        # A loaded machine (the harness runs in real time) may corrupt or lose a few frames on the pty: none of
        # them was accepted (every accepted position is the rod's, checked above), and they stay a small share of
        # what the run received (it failed once with "zero CRC errors" on a busy 2-core machine, issue 11).
        st = act.stats
        broken = st["crc_errors"] + st["cobs_errors"] + st["runts"] + st["seq_gaps"]
        assert st["frames_rx"] > 50 and broken <= max(3, 0.05 * st["frames_rx"]), st


def test_out_of_range_and_malformed_commands_are_refused_by_the_firmware(harness):
    _, pty = harness
    with connected(pty) as act:
        with pytest.raises(OutOfRangeError, match="OUT_OF_RANGE"):
            act._command(Command.MOVE, 60_000, 5_000)
        with pytest.raises(OutOfRangeError, match="INVALID_ARG|OUT_OF_RANGE"):
            act._command(Command.SET_LIMITS, 20_000, 10_000, 5_000)
        act._port.write(b"\x13\x37garbage\xff\x00")                 # garbage: ignored, no ACK
        act._port.write(encode_frame(Command.MOVE, 200, b"\x01"))  # wrong length: ACK BAD_LENGTH
        time.sleep(0.2)
        assert act.stats["unexpected_acks"] >= 1                   # the BAD_LENGTH ACK nobody waited for
        assert act.status().state is State.IDLE
        assert abs(act.move_to(8.0, 10.0) - 8.0) <= 0.1             # and the link is still fine


def test_a_firmware_reset_mid_move_is_detected_and_re_checked(harness):
    proc, pty = harness
    with connected(pty) as act:
        act.start_move(30.0, 5.0)
        time.sleep(0.3)
        proc.send_signal(signal.SIGUSR1)                            # the harness resets the AVR
        with pytest.raises(DeviceUnavailable, match="firmware reset"):
            act.wait_until_settled(timeout_s=10.0)
        assert any(getattr(e, "event", None) is Event.BOOT for e in act.events())
        tel = act.status()
        assert tel.state is State.IDLE and act.link_problem is None and act.stats["resets"] >= 1


def test_a_host_that_dies_mid_move_leaves_the_motor_stopped_by_the_watchdog(harness):
    _, pty = harness
    # the default envelope is 0.5..10 mm: 5 -> 10 mm at 1 mm/s is still running when the host dies
    host = subprocess.Popen([sys.executable, "-m", "rig", "actuator", "move", "--port", pty, "--to", "10",
                             "--speed", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        LineReader(host.stderr).wait_for("moving to 10", timeout_s=60)
        time.sleep(0.5)
    finally:
        host.kill()                                                 # no Ctrl-C handler runs: the host is silent
        host.wait(timeout=10)
    # The watchdog trips 500 ms of *device* time after the last heartbeat (a loaded machine runs simavr slower
    # than the wall): listen to its telemetry without sending a byte (a new host would feed the watchdog).
    with serial.Serial(pty, 115200, timeout=0.05) as port:
        reader, states, deadline = FrameReader(port), [], time.monotonic() + 30
        while State.FAULT not in states and time.monotonic() < deadline:
            states += [State(parse_telemetry(f[2])["state"]) for f in reader.read(0.2) if f[0] == MSG_TELEMETRY]
    assert State.FAULT in states, states[-5:]
    with connected(pty) as act:
        tel = act.status()
        assert tel.state is State.FAULT and tel.faults & Fault.WATCHDOG and tel.output == 0
        first = tel.position_mm
        time.sleep(0.3)
        assert abs(act.status().position_mm - first) < 0.05            # not moving any more
        with pytest.raises(ActuatorFault, match="FAULTED"):
            act.start_move(10.0, 5.0)


def test_the_harness_vanishing_mid_move_is_reported(harness):
    proc, pty = harness
    with connected(pty) as act:
        act.start_move(30.0, 5.0)
        time.sleep(0.2)
        stop_harness(proc)
        with pytest.raises(DeviceUnavailable, match="link lost|port went away"):
            act.wait_until_settled(timeout_s=10.0)
        assert act.link_problem is not None


def test_ctrl_c_over_simavr_stops_the_real_firmware(harness):
    _, pty = harness
    cmd = subprocess.Popen([sys.executable, "-m", "rig", "actuator", "move", "--port", pty, "--to", "10",
                            "--speed", "1", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        err_lines = LineReader(cmd.stderr)
        err_lines.wait_for("moving to 10", timeout_s=60)
        time.sleep(0.5)
        cmd.send_signal(signal.SIGINT)
        cmd.wait(timeout=30)
        out, err = cmd.stdout.read(), err_lines.rest()
    finally:
        cmd.kill()
    assert cmd.returncode == 130, err
    final = json.loads(out)
    assert final["stopped"] and final["state"] == "IDLE" and final["position_mm"] < 9.9


def test_open_actuator_simavr_url_starts_and_stops_its_own_harness(built):
    act = open_actuator("simavr://?start-mm=6&pot-nonlin-pct=0")   # a linear pot: it reads where the rod is
    with act:
        act.connect()
        assert abs(act.status().position_mm - 6.0) < 0.2
    assert act.process.poll() is not None


def _firmware_sim(*args):
    return subprocess.Popen([sys.executable, "-m", "rig", "firmware", "sim", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_rig_firmware_sim_from_the_end_stop_moves_the_rod_to_8_mm_and_stops_on_ctrl_c(built, tmp_path):
    """Issue 11's check as a user types it: `rig firmware sim --start-mm 0`, then `rig actuator move --to 8`. The
    simulated rig has been brought up (its EEPROM holds a calibration), so the rod, not only the reading, is at 8."""
    truth = tmp_path / "truth"
    proc = _firmware_sim("--start-mm", "0", "--truth", str(truth))
    try:
        pty = LineReader(proc.stdout).wait_for("PTY /dev/", timeout_s=60).strip().split(None, 1)[1]
        moved = subprocess.run([sys.executable, "-m", "rig", "actuator", "move", "--port", pty, "--to", "8",
                                "--json"], capture_output=True, text=True, timeout=120)
        assert moved.returncode == 0, moved.stderr
        assert abs(json.loads(moved.stdout)["position_mm"] - 8.0) <= 0.1
        with connected(pty) as act:
            assert act.info.calibrated
            act.status()                      # the truth file is rewritten every 10 ms of simulated time
            rod_mm = float(truth.read_text().split()[1])
        assert abs(rod_mm - 8.0) <= 0.1
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        err = proc.stderr.read()
    finally:
        proc.kill()                        # the harness goes with it (it watches its parent)
    assert proc.returncode == 0 and "stopping the simavr harness" in err and "Traceback" not in err


def test_rig_firmware_sim_uncalibrated_boots_a_blank_eeprom(built):
    proc = _firmware_sim("--uncalibrated", "--start-mm", "7", "--pot-nonlin-pct", "0")
    try:
        pty = LineReader(proc.stdout).wait_for("PTY /dev/", timeout_s=60).strip().split(None, 1)[1]
        with connected(pty) as act:
            assert not act.info.calibrated
            assert abs(act.status().position_mm - 7.0) < 0.2    # a linear pot: the nominal two points hold
    finally:
        proc.kill()


def test_stop_mid_move_holds_close_to_where_it_was(harness):
    _, pty = harness
    with connected(pty) as act:
        act.start_move(30.0, 10.0)
        time.sleep(0.8)
        act.stop()
        # the device handled STOP before this STATUS (one command at a time, in order): where the rod was then
        at_stop = act.status(fresh=True)
        assert at_stop.position_mm > 2.0                        # it was moving (10 mm/s from ~5 mm)
        tel = at_stop
        deadline = time.monotonic() + 30.0                     # device time, below, decides; this only bounds a hang
        while tel.t_device_s < at_stop.t_device_s + 0.8 and time.monotonic() < deadline:
            time.sleep(0.05)
            tel = act.status()
        # stopped from 10 mm/s: it brakes to a target within the braking distance past the stop (~1 mm at the
        # firmware's deceleration), never back beyond the noise, and holds there
        assert at_stop.position_mm <= at_stop.target_mm < at_stop.position_mm + 1.5
        assert tel.state is State.HOLDING and at_stop.position_mm - 0.1 < tel.position_mm < at_stop.position_mm + 1.5
        assert abs(tel.position_mm - at_stop.target_mm) <= 0.1 and abs(tel.position_mm - tel.target_mm) <= 0.1


def test_a_hung_application_stops_feeding_the_watchdog_so_the_firmware_stops_the_motor(harness):
    """The reader thread is alive and could heartbeat forever; the driver stops once the caller falls silent."""
    from rig.hardware._serial_actuator import APP_SILENT_S
    _, pty = harness
    with connected(pty) as act:
        start_mm = act.status().position_mm
        act.start_move(40.0, 2.0)
        # the application "hangs": no call at all, for APP_SILENT_S (host time: then the heartbeats stop) and the
        # 500 ms watchdog of device time, which a loaded machine stretches (allowed down to a fifth of real time)
        time.sleep(APP_SILENT_S + 2.5)
        tel = act.status()
        assert tel.state is State.FAULT and tel.faults & Fault.WATCHDOG and tel.output == 0
        # stopped about APP_SILENT_S + the 0.5 s watchdog after the start, at 2 mm/s: ~5 mm of travel, far short
        # of 40 (0.5 s of slack and the uncalibrated pot's slope, ~6 % steeper than nominal here, allowed for)
        assert tel.position_mm - start_mm < 2.0 * (APP_SILENT_S + 0.5 + 0.5)


def test_limits_set_before_a_firmware_reset_are_set_again_before_anything_moves(harness):
    proc, pty = harness
    with connected(pty) as act:
        act.move_to(15.0, 10.0)
        act.set_limits(10.0, 30.0, 8.0)
        proc.send_signal(signal.SIGUSR1)
        time.sleep(0.5)
        act.home(timeout_s=10.0)                                    # re-checks the device, re-sends the limits
        assert act.status().position_mm == pytest.approx(10.0, abs=0.1)   # the soft minimum, not the boot 1 mm
