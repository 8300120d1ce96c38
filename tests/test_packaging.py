"""A package that installs by its own name: version, logging through the stdlib, firmware reachable when installed.

The full check (wheel from a clean copy, fresh venv, `rig run --sim` from it) is tools/check_wheel.sh: it
downloads the dependencies and takes minutes, so it is not a test."""

import logging
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import rig
from rig.cli import setup_logging
from rig.errors import DeviceUnavailable
from rig.hardware import _open

ROOT = Path(__file__).resolve().parents[1]


def _rig(*args):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=120, env=env)


def test_the_distribution_has_its_own_name_an_spdx_license_and_ships_py_typed():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    project = meta["project"]
    assert project["name"] == rig.DISTRIBUTION == "rml-glove-rig" and project["scripts"] == {"rig": "rig.cli:main"}
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"] and (ROOT / "LICENSE").exists()
    assert "Typing :: Typed" in project["classifiers"] and (ROOT / "rig" / "py.typed").exists()
    assert "py.typed" in meta["tool"]["setuptools"]["package-data"]["rig"]


def test_version_prints_the_version():
    p = _rig("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"rig {rig.version()}" and rig.version()[0].isdigit()


def test_verbose_and_quiet_set_the_rig_logger_level_with_one_stderr_handler():
    logger = logging.getLogger("rig")
    try:
        for verbose, quiet, level in ((0, 0, logging.WARNING), (1, 0, logging.INFO), (2, 0, logging.DEBUG),
                                      (5, 0, logging.DEBUG), (0, 1, logging.ERROR), (1, 1, logging.WARNING)):
            setup_logging(verbose, quiet)
            assert logger.level == level
        handlers = [h for h in logger.handlers if getattr(h, "_rig_cli", False)]
        assert len(handlers) == 1 and handlers[0].stream is sys.stderr
    finally:
        for h in [h for h in logger.handlers if getattr(h, "_rig_cli", False)]:
            logger.removeHandler(h)
        logger.setLevel(logging.NOTSET)


def test_a_link_loss_and_a_retry_are_logged_not_only_counted(caplog):
    from rig.hardware import VirtualClock
    from rig.devices import open_actuator
    clock = VirtualClock()
    act = open_actuator("sim://?start_mm=5", clock=clock)
    act.connect()
    with caplog.at_level(logging.INFO, logger="rig"):
        act.start_move(40.0, 5.0)
        act.transport.silence(0.6)
        with pytest.raises(DeviceUnavailable):
            act.wait_until_settled(timeout_s=5.0)
        for _ in range(50):
            clock.sleep(0.01)
            act.poll()
    act.close()
    records = [(r.name, r.levelno, r.getMessage()) for r in caplog.records]
    assert any(n == "rig.hardware._serial_actuator" and lvl == logging.WARNING and "link lost" in m
               for n, lvl, m in records), records
    assert any(lvl == logging.INFO and "link restored" in m for _, lvl, m in records), records


def test_an_installed_rig_builds_the_firmware_from_the_sources_shipped_in_the_package(tmp_path, monkeypatch):
    package = tmp_path / "site-packages" / "rig"
    (package / "_firmware" / "sim").mkdir(parents=True)
    (package / "_firmware" / "Makefile").write_text("all:\n")
    (package / "_firmware" / "sim" / "rig_simavr.c").write_text("/* harness */\n")
    monkeypatch.setattr(_open, "_CHECKOUT_FIRMWARE", tmp_path / "no-checkout" / "firmware")
    monkeypatch.setattr(_open.resources, "files", lambda name: package)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    root = _open.firmware_dir()
    assert root.parent == tmp_path / "cache" / "rig" and root.name.startswith(f"firmware-{rig.version()}-")
    assert (root / "Makefile").read_text() == "all:\n" and (root / "sim" / "rig_simavr.c").exists()
    elf, harness = _open.firmware_paths()
    assert elf == root / "build" / "rig_actuator.elf" and harness == root / "sim" / "build" / "rig_simavr"
    assert _open.firmware_dir() == root   # the copy is made once
    # a reinstall of the same version with other sources gets a fresh copy, not the stale one
    (package / "_firmware" / "sim" / "rig_simavr.c").write_text("/* harness, changed */\n")
    fresh = _open.firmware_dir()
    assert fresh != root and (fresh / "sim" / "rig_simavr.c").read_text() == "/* harness, changed */\n"


def test_without_shipped_sources_the_error_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setattr(_open, "_CHECKOUT_FIRMWARE", tmp_path / "no-checkout" / "firmware")
    monkeypatch.setattr(_open.resources, "files", lambda name: tmp_path / "empty")
    with pytest.raises(DeviceUnavailable, match=r"pip install rml-glove-rig"):
        _open.firmware_dir()


def test_the_build_hook_puts_the_firmware_sources_into_the_package(tmp_path):
    """setup.py's build_py copies firmware/ (without build output) to rig/_firmware, which the wheel ships."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("rig_setup", ROOT / "setup.py")
    setup = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(setup)
    shipped = setup.copy_firmware(tmp_path)
    assert shipped == tmp_path / "rig" / "_firmware"
    tracked = subprocess.run(["git", "ls-files", "firmware"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert tracked and all((shipped / Path(f).relative_to("firmware")).is_file() for f in tracked)
    assert not list(shipped.rglob("build")) and not list(shipped.rglob("*.o"))
