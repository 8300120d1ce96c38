#!/usr/bin/env bash
# Installs everything the rig and its tests need on a fresh Debian machine (as root): the AVR toolchain and
# simavr for the firmware and firmware-in-the-loop tests, avrdude to flash a real Uno (make -C firmware flash),
# libjpeg-turbo's headers for the partial JPEG decoder (rig.hardware._jpegrows, built by setup.py) and Python's
# for it and the marker refinement (rig.vision._refine), then the package with its test extra.
set -euo pipefail
cd "$(dirname "$0")/.."
if command -v apt-get >/dev/null 2>&1; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends \
    make gcc libc6-dev pkg-config gcc-avr avr-libc binutils-avr arduino-core-avr simavr libsimavr-dev libelf-dev socat avrdude \
    libjpeg-dev python3-dev >/dev/null
fi
python3 -m pip install -q --disable-pip-version-check -e '.[test]'
