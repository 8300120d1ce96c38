"""`rig ports`, `rig actuator ...`, `rig firmware sim` and `rig bench serial`.

--port takes a device path or a URL (serial://, sim://, simavr://). Ctrl-C or SIGTERM during a command stops the
actuator before the program exits, and says so (stderr, and a JSON object with --json).
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from rig.cli import app, bench_app
from rig.cli._common import emit_json, log
from rig.errors import RigError
from rig.hardware._messages import _name as _code_name   # a newer firmware's unknown state: its number, no crash

actuator_app = typer.Typer(help="Talk to the actuator: status, move, home, jog, stop, clear, bringup.",
                           no_args_is_help=True)
firmware_app = typer.Typer(help="The actuator firmware: run it in simavr.", no_args_is_help=True)
app.add_typer(actuator_app, name="actuator")
app.add_typer(firmware_app, name="firmware")

PortOpt = Annotated[str, typer.Option("--port", help="device path or URL: serial://PATH, sim://?opts, simavr://")]
JsonOpt = Annotated[bool, typer.Option("--json", help="print one JSON object on stdout")]
ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="rig configuration TOML: its [actuator] envelope "
                                                                    "(min_mm, max_mm, max_speed_mm_s) is sent first")]
ClearOpt = Annotated[bool, typer.Option("--clear-fault", help="if a fault is latched, show why and clear it first")]


@app.command("ports")
def ports_cmd(json_out: JsonOpt = False):
    """List the serial ports on this machine."""
    from rig.hardware import list_ports
    ports = list_ports()
    if json_out:
        emit_json({"ports": ports})
        return
    if not ports:
        log("no serial ports found")
    for p in ports:
        typer.echo(f"{p['device']}\t{p['description']}\t{p['hwid']}")


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


@contextlib.contextmanager
def _actuator(port: str, json_out: bool, config: Path | None = None):
    """Open, connect and send the configured safe envelope (limits and speed: every command, every connect; the
    driver re-sends it after a device reset); on any exit (Ctrl-C and SIGTERM included) stop the motor and close."""
    from rig.devices import open_actuator
    from rig.run import load_config
    a = load_config(config)["actuator"]
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    act = open_actuator(port)
    try:
        act.connect()
        act.set_limits(a["min_mm"], a["max_mm"], a["max_speed_mm_s"])
        yield act
    except KeyboardInterrupt:
        act.close()
        final = act.closed_telemetry
        if final is not None:
            log(f"rig: interrupted: actuator stopped (state {_code_name(final.state)}, output {final.output}) at "
                f"{final.position_mm:.3f} mm")
        else:
            log(f"rig: interrupted: could not confirm the stop ({act.link_problem}); the firmware watchdog "
                "turns the motor off within its timeout")
        if json_out:
            emit_json({"interrupted": True, "stopped": final is not None,
                       "state": _code_name(final.state) if final else None,
                       "position_mm": final.position_mm if final else None})
        raise typer.Exit(130)
    finally:
        act.close()
        signal.signal(signal.SIGTERM, previous)


def _clear(act, port: str) -> list[str]:
    """Show the latched fault's reasons, then CLEAR_FAULT; returns the reasons (empty if nothing was latched)."""
    from rig.hardware._messages import fault_reasons
    tel = act.status(fresh=True)
    if not tel.latched:
        return []
    reasons = fault_reasons(tel.faults) or [f"{tel.state.name}: latched with no fault bit"]
    log(f"actuator on {port} is {tel.state.name} at {tel.position_mm:.3f} mm:")
    for r in reasons:
        log(f"  {r}")
    act.clear_fault()
    log("cleared (motor off, IDLE); remove the cause before moving again")
    return reasons


def _ready_to_move(act, port: str, clear_fault: bool) -> list[str]:
    """Refuse to command a latched device unless --clear-fault (then show the reasons and clear)."""
    from rig.errors import ActuatorFault
    from rig.hardware._messages import fault_names
    tel = act.status(fresh=True)
    if not tel.latched:
        return []
    if not clear_fault:
        raise ActuatorFault(f"actuator is {tel.state.name} ({', '.join(fault_names(tel.faults)) or 'latched'}) at "
                            f"{tel.position_mm:.3f} mm; see why and clear it with `rig actuator clear --port {port}`, "
                            "or add --clear-fault")
    return _clear(act, port)


def _status_json(act, tel) -> dict:
    info = act.info
    return {"firmware": info.firmware, "protocol": info.protocol, "build": info.build, "source": act.source,
            "calibrated": info.calibrated, "calibration_points": info.calibration_points,
            "position_mm": tel.position_mm, "target_mm": tel.target_mm, "state": _code_name(tel.state),
            "faults": tel.to_dict()["faults"], "output": tel.output,
            "adc_x16": tel.adc, "adc_counts": tel.adc_counts, "wiper_v": tel.wiper_v,
            "limits": dict(zip(("min_mm", "max_mm", "max_speed_mm_s"), act.limits))}


@actuator_app.command("status")
def status_cmd(port: PortOpt, config: ConfigOpt = None, json_out: JsonOpt = False):
    """Handshake and print firmware, calibration, position (calibrated), raw pot reading and state."""
    with _actuator(port, json_out, config) as act:
        out = _status_json(act, act.status())
    if json_out:
        emit_json(out)
    else:
        cal = f"calibrated ({out['calibration_points']} points)" if out["calibrated"] else "NOT calibrated (nominal)"
        typer.echo(f"{out['firmware']} (protocol {out['protocol']}, build {out['build']}) on {out['source']}: "
                   f"{out['state']} at {out['position_mm']:.3f} mm, feedback {cal}; pot ADC {out['adc_counts']:.2f} "
                   f"counts ({out['wiper_v']:.4f} V)" + (f", faults {out['faults']}" if out['faults'] else ""))


@actuator_app.command("clear")
def clear_cmd(port: PortOpt, config: ConfigOpt = None, json_out: JsonOpt = False):
    """Show why a fault or e-stop is latched, then clear it (the motor stays off, IDLE)."""
    with _actuator(port, json_out, config) as act:
        reasons = _clear(act, port)
        tel = act.status(fresh=True)
    if not reasons:
        log(f"nothing latched on {port} ({tel.state.name})")
    if json_out:
        emit_json({"cleared": bool(reasons), "reasons": reasons, "state": tel.state.name,
                   "position_mm": tel.position_mm})


def _move_timeout(act, to: float, speed: float | None, given: float | None, config) -> float:
    """--timeout, or the travel time with a margin but never under actuator.move_timeout_s (a loaded machine runs
    the simavr twin slower than real time; a real rig under load is slower too)."""
    if given is not None:
        return given
    from rig.run import load_config
    here = act.status().position_mm
    travel = abs(to - here) / (speed or act.limits[2]) * 1.5 + 2.0
    return max(travel, float(load_config(config)["actuator"]["move_timeout_s"]))


@actuator_app.command("move")
def move_cmd(port: PortOpt,
             to: Annotated[float, typer.Option("--to", help="target position, mm")],
             speed: Annotated[Optional[float], typer.Option("--speed", help="mm/s (default: the speed limit)")] = None,
             timeout: Annotated[Optional[float], typer.Option("--timeout", help="s to settle")] = None,
             config: ConfigOpt = None, clear_fault: ClearOpt = False, json_out: JsonOpt = False):
    """Move to a position inside the configured envelope and return when it is reached (within 0.1 mm)."""
    import math
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        raise RigError(f"--timeout {timeout!r} must be a positive number of seconds")   # before the port opens
    with _actuator(port, json_out, config) as act:
        act.check_move(to, act.limits[2] if speed is None else speed)   # refuse before anything is sent
        cleared = _ready_to_move(act, port, clear_fault)
        log(f"moving to {to:g} mm" + (f" at {speed:g} mm/s" if speed else ""))
        reached = act.move_to(to, speed, timeout_s=_move_timeout(act, to, speed, timeout, config))
    if json_out:
        emit_json({"position_mm": reached, "target_mm": to, "cleared": cleared})
    else:
        typer.echo(f"at {reached:.3f} mm (target {to:g} mm)")


@actuator_app.command("home")
def home_cmd(port: PortOpt, config: ConfigOpt = None, clear_fault: ClearOpt = False, json_out: JsonOpt = False):
    """Move to the home position: the envelope's lower limit (actuator.min_mm)."""
    with _actuator(port, json_out, config) as act:
        cleared = _ready_to_move(act, port, clear_fault)
        reached = act.home()
    if json_out:
        emit_json({"position_mm": reached, "target_mm": act.limits[0], "cleared": cleared})
    else:
        typer.echo(f"home at {reached:.3f} mm")


@actuator_app.command("jog")
def jog_cmd(port: PortOpt,
            by: Annotated[Optional[float], typer.Option("--by", help="closed loop: move this many mm (+ extends), "
                                                                     "inside the envelope")] = None,
            pulse: Annotated[Optional[int], typer.Option("--pulse", help="open loop: drive at this duty (-102..102 of "
                                                                         "255, + extends) ...")] = None,
            ms: Annotated[int, typer.Option("--ms", help="... for this many ms (1..1000)")] = 200,
            speed: Annotated[float, typer.Option("--speed", help="mm/s for --by")] = 2.0,
            config: ConfigOpt = None, clear_fault: ClearOpt = False, json_out: JsonOpt = False):
    """Nudge the rod: --by MM (closed loop) or --pulse DUTY --ms N (open loop, bounded by the firmware; it stops at
    a soft limit and when the rod stalls)."""
    from rig.errors import ConfigError
    if (by is None) == (pulse is None):
        raise ConfigError("give one of --by MM (closed loop) or --pulse DUTY (open loop)")
    with _actuator(port, json_out, config) as act:
        cleared = _ready_to_move(act, port, clear_fault)
        before = act.status().position_mm
        if by is not None:
            target = before + by
            act.check_move(target, speed)
            reached = act.move_to(target, speed, timeout_s=_move_timeout(act, target, speed, None, config))
            ended = "REACHED"
        else:
            event, tel = act.open_loop(pulse, ms)
            reached, ended = tel.position_mm, getattr(getattr(event, "event", None), "name", str(event))
    if json_out:
        emit_json({"from_mm": before, "position_mm": reached, "moved_mm": reached - before, "ended": ended,
                   "cleared": cleared})
    else:
        typer.echo(f"{before:.3f} -> {reached:.3f} mm ({reached - before:+.3f} mm, {ended})")


@actuator_app.command("bringup")
def bringup_cmd(port: PortOpt,
                reference: Annotated[Optional[str], typer.Option(
                    "--reference", help="where the true positions come from: omit to be prompted for a dial-gauge "
                                        "reading at each point; FILE (CSV target_mm,reference_mm or JSON); 'sim' (the "
                                        "twins' true rod)")] = None,
                points: Annotated[int, typer.Option("--points", help="calibration points over the envelope (5..12)")] = 7,
                ends: Annotated[str, typer.Option("--ends", help="end stops to find: lower | both (detach the linkage: "
                                                                 "the rod travels 50 mm) | none")] = "lower",
                check: Annotated[bool, typer.Option("--check/--no-check", help="after storing, check between the "
                                                                               "points against the reference")] = True,
                config: ConfigOpt = None, json_out: JsonOpt = False):
    """Guided first power-on: pot reading, direction check (open-loop pulses), end stop(s), feedback calibration over
    the configured envelope stored in the device's EEPROM (docs/firmware.md)."""
    from rig.errors import ConfigError
    from rig.hardware._bringup import FileReference, PromptReference, SimReference, run_bringup
    from rig.run import load_config
    if ends not in ("lower", "both", "none"):
        raise ConfigError(f"--ends {ends!r} must be lower, both or none")
    a = load_config(config)["actuator"]
    with _actuator(port, json_out, config) as act:
        if reference is None:
            if not sys.stdin.isatty():
                raise ConfigError("bringup prompts for gauge readings; give --reference FILE (or 'sim') when stdin "
                                  "is not a terminal")
            ref = PromptReference(ask=input, say=log)
        elif reference == "sim":
            ref = SimReference(act)
        else:
            ref = FileReference(reference)
        info = act.info
        log(f"{info.firmware} (protocol {info.protocol}, build {info.build}) on {act.source}; envelope "
            f"{a['min_mm']:g}..{a['max_mm']:g} mm")
        cleared = _clear(act, port)
        rep = run_bringup(act, min_mm=a["min_mm"], max_mm=a["max_mm"], speed_mm_s=min(a["max_speed_mm_s"], 4.0),
                          reference=ref, n_points=points, ends=ends, do_verify=check, log=log)
    out = {**rep.to_dict(), "cleared": cleared, "reference": ref.name}
    if json_out:
        emit_json(out)
    else:
        v = rep.verify.get("max_error_mm")
        typer.echo(f"bring-up done: feedback calibrated at {len(rep.points)} points (before: up to "
                   f"{rep.fit['before_max_error_mm']:.3f} mm off" + (f"; checked: within {v:.3f} mm" if v is not None
                                                                    else "") + ")")


@actuator_app.command("stop")
def stop_cmd(port: PortOpt, config: ConfigOpt = None, json_out: JsonOpt = False):
    """Stop the motor (it is left off)."""
    with _actuator(port, json_out, config) as act:
        act.stop()
    final = act.closed_telemetry
    out = {"stopped": final is not None, "state": _code_name(final.state) if final else None,
           "position_mm": final.position_mm if final else None}
    if json_out:
        emit_json(out)
    else:
        typer.echo(f"stopped: {out['state']} at {out['position_mm']} mm")


def ensure_firmware_built() -> None:
    """Build the firmware ELF and the simavr harness if they are missing (clear error without a toolchain)."""
    from rig.hardware._open import firmware_dir, firmware_paths
    elf, harness = firmware_paths()
    if elf.exists() and harness.exists():
        return
    missing = [tool for tool in ("make", "avr-gcc", "gcc", "pkg-config") if shutil.which(tool) is None]
    if missing:
        raise RigError(f"cannot build the firmware: {', '.join(missing)} not found; install the toolchain with "
                       "tools/install-deps.sh (gcc-avr, avr-libc, simavr, libsimavr-dev)")
    import fcntl
    with open(firmware_dir() / ".make.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # one make at a time: parallel runs or test workers share the tree
        for target in ([], ["sim"]):
            proc = subprocess.run(["make", "-C", str(firmware_dir()), *target], capture_output=True, text=True)
            if proc.returncode != 0:
                tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
                raise RigError(f"make -C firmware {' '.join(target)} failed: {tail[0]}")


@firmware_app.command("sim", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def firmware_sim_cmd(ctx: typer.Context,
                     uncalibrated: Annotated[bool, typer.Option(
                         "--uncalibrated", help="a blank EEPROM, as a new board's (for practising `rig actuator "
                                                "bringup`); default: the feedback calibration bring-up leaves")] = False):
    """Run the real firmware in simavr; prints `PTY <path>` first, runs until Ctrl-C/SIGTERM.

    By default the simulated rig has been brought up: its EEPROM holds a feedback calibration (as `rig run --sim`'s
    twin). Extra options go to the harness (e.g. --lag-ms 30 --backlash 0.05 --start-mm 5 --stall-at 40).
    """
    from rig.hardware._open import start_harness, stop_process
    ensure_firmware_built()
    proc, pty = start_harness(list(ctx.args) + ([] if uncalibrated else ["--calibrated"]))
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        sys.stdout.write(f"PTY {pty}\n")
        sys.stdout.flush()
        log(f"simavr harness running (pid {proc.pid}); Ctrl-C to stop")
        for line in proc.stdout:   # pass on what the harness prints until it exits or we are stopped
            sys.stdout.write(line)
            sys.stdout.flush()
        proc.wait()
        if proc.returncode:
            raise RigError(f"simavr harness exited with code {proc.returncode}")
    except KeyboardInterrupt:
        log("stopping the simavr harness")
    finally:
        stop_process(proc)
        signal.signal(signal.SIGTERM, previous)


@bench_app.command("serial")
def bench_serial_cmd(json_out: JsonOpt = False,
                     pings: Annotated[int, typer.Option("--pings", help="round trips per transport")] = 500,
                     soak: Annotated[int, typer.Option("--soak", help="messages in the simavr soak")] = 10_000):
    """Command round trip over the simavr pty vs the in-process sim, and a lossless soak."""
    from rig.cli._common import load_benchmark
    result = load_benchmark("serial").run_serial_benchmark(pings=pings, soak_messages=soak)
    if json_out:
        emit_json(result)
        return
    for name in ("simavr", "inprocess"):
        r = result[name]
        if r.get("skipped"):
            typer.echo(f"{name}: skipped ({r['skipped']})")
        else:
            typer.echo(f"{name}: round trip median {r['median_ms']:.2f} ms, p95 {r['p95_ms']:.2f} ms")
    soak_r = result.get("soak", {})
    if soak_r and not soak_r.get("skipped"):
        typer.echo(f"soak: {soak_r['messages']} messages, {soak_r['lost_frames']} frames lost, "
                   f"{soak_r['errors']} framing errors")
