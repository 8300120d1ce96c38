"""The firmware builds with the Debian AVR toolchain, fits the Uno, and its host-side C tests pass.

Skipped when the toolchain or libsimavr is missing and CI is unset; a failure when CI is set.
"""

from __future__ import annotations

import re

import pytest

try:
    from fixtures_firmware import ELF, FIRMWARE_DIR, HARNESS, build_firmware, run_make, skip_or_fail_without_toolchain
except ImportError:  # imported as a package module
    from tests.fixtures_firmware import (  # type: ignore[no-redef]
        ELF, FIRMWARE_DIR, HARNESS, build_firmware, run_make, skip_or_fail_without_toolchain,
    )

pytestmark = [pytest.mark.simavr, pytest.mark.timeout(300)]

UNO_FLASH_BYTES = 32 * 1024 - 512  # minus the optiboot bootloader
UNO_RAM_BYTES = 2 * 1024


def test_make_builds_the_elf_and_hex_and_reports_flash_and_ram_under_the_uno_limits():
    skip_or_fail_without_toolchain()
    build_firmware()
    proc = run_make("size")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert ELF.exists() and (FIRMWARE_DIR / "build" / "rig_actuator.hex").exists()
    program = re.search(r"Program:\s+(\d+) bytes", proc.stdout)
    data = re.search(r"Data:\s+(\d+) bytes", proc.stdout)
    assert program and data, f"no avr-size report in:\n{proc.stdout}"
    flash, ram = int(program.group(1)), int(data.group(1))
    print(f"flash {flash} B, static RAM {ram} B")
    assert 1000 < flash < UNO_FLASH_BYTES
    # leave at least 1 KiB of the 2 KiB for the stack (frames are built on it)
    assert 100 < ram < UNO_RAM_BYTES - 1024


def test_make_test_runs_the_host_unit_tests_and_the_parser_fuzz_loop_without_failures():
    skip_or_fail_without_toolchain()
    proc = run_make("test")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    for suite in ("test_protocol", "test_controller"):
        match = re.search(rf"{suite}: (\d+) checks, (\d+) failed", out)
        assert match and int(match.group(1)) > 100 and match.group(2) == "0", out
    fuzz = re.search(r"fuzz_protocol: (\d+) iterations.*?(\d+) failed", out)
    assert fuzz and int(fuzz.group(1)) >= 100000 and fuzz.group(2) == "0", out


def test_make_sim_builds_the_harness():
    skip_or_fail_without_toolchain()
    build_firmware()
    proc = run_make("sim")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert HARNESS.exists()
