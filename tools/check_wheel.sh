#!/usr/bin/env bash
# The package installs by its own name: build a wheel from a clean copy of HEAD, install it into a fresh venv and
# run `rig --version`, a 1 s simulated run and `rig firmware sim --help` from it (outside the source tree).
# Needs the package index (the venv installs the dependencies); takes a few minutes. Usage: tools/check_wheel.sh
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
git -C "$repo" archive --format=tar HEAD | tar -x -C "$work" --one-top-level=src
python3 -m pip install -q build >/dev/null
python3 -m build --wheel --outdir "$work/dist" "$work/src" >"$work/build.log" 2>&1 || { tail -20 "$work/build.log"; exit 1; }
wheel="$(ls "$work"/dist/*.whl)"
echo "wheel: $(basename "$wheel")"
listing="$(unzip -l "$wheel")"   # (not piped into grep -q: with pipefail an early grep exit fails the pipe)
grep -q "rig/_firmware/Makefile" <<<"$listing" || { echo "firmware sources missing from the wheel"; exit 1; }
grep -q "rig/py.typed" <<<"$listing" || { echo "py.typed missing from the wheel"; exit 1; }
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install -q "$wheel"
cd "$work"                                   # nothing of the source tree on the path
rig="$work/venv/bin/rig"
"$rig" --version
"$rig" run --sim --fast --duration 1 --out "$work/ds" --no-progress
"$rig" firmware sim --help >/dev/null && echo "rig firmware sim --help: ok"
# the harness and the firmware build from the wheel's sources (the harness links the firmware's own calibration code)
first="$(timeout 120 "$rig" firmware sim --start-mm 0 2>/dev/null | head -1 || true)"
[[ "$first" == PTY\ /dev/* ]] || { echo "rig firmware sim from the wheel printed no PTY line (got: $first)"; exit 1; }
echo "rig firmware sim from the wheel: $first"
"$work/venv/bin/python" -c "from rig.hardware._open import firmware_dir; print('firmware sources:', firmware_dir())"
# the partial JPEG decoder compiled into the wheel (rows), or not built (whole: no libjpeg headers when it was built)
"$work/venv/bin/python" -c "from rig.hardware._jpeg import partial_decoder; print('JPEG decoder:', partial_decoder())"
# the tracked markers' refinement compiled into the wheel (C), or not built (Python: no Python headers)
"$work/venv/bin/python" -c "import rig.vision._blobs as b; print('marker refinement:', 'C' if b._refine else 'Python')"
echo "wheel check passed"
