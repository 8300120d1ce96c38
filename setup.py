"""Build hook (everything else is in pyproject.toml): ship the firmware sources inside the package as
rig/_firmware, so `rig firmware sim` and `simavr://` work from an installed wheel (rig.hardware firmware_dir); and
build the partial JPEG decoder rig.hardware._jpegrows against the system's libjpeg-turbo (Debian: libjpeg-dev).
It is optional: without the library's headers the build goes on without it, and tracked frames are then decoded
whole (the same pixels, ~2x the CPU; `rig bench run` says which decoder ran). Likewise rig.vision._refine, the
tracked markers' refinement in C (Python's headers only: python3-dev; built without fast-math or FMA contraction,
its floats must follow OpenCV's): without it refine_blobs runs its Python path, the same blobs at ~5x the CPU."""

import shutil
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_py import build_py

FIRMWARE = Path(__file__).resolve().parent / "firmware"


def copy_firmware(build_lib) -> Path:
    """firmware/ without build output → <build_lib>/rig/_firmware."""
    target = Path(build_lib) / "rig" / "_firmware"
    shutil.rmtree(target, ignore_errors=True)
    shutil.copytree(FIRMWARE, target, ignore=shutil.ignore_patterns("build", "*.o", "*.d", "__pycache__"))
    return target


class BuildPyWithFirmware(build_py):
    def run(self):
        super().run()
        if FIRMWARE.is_dir():
            copy_firmware(self.build_lib)


if __name__ == "__main__":   # setuptools' build backend runs this file as __main__
    setup(cmdclass={"build_py": BuildPyWithFirmware},
          ext_modules=[Extension("rig.hardware._jpegrows", ["rig/hardware/_jpegrows.c"], libraries=["jpeg"],
                                 optional=True),
                       Extension("rig.vision._refine", ["rig/vision/_refine.c"], optional=True,
                                 extra_compile_args=["-ffp-contract=off"])])
