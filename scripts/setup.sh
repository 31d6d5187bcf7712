#!/usr/bin/env bash
# Installs what swatch needs on a fresh Debian machine (run as root or with sudo):
# OpenCV 4.6 with contrib (the Rust bindings are generated against it, with clang),
# openimageio-tools (oiiotool checks our EXRs), python3-opencv (reference in tests), piexif
# and exiftool (EXIF written by other tools, in tests), chromium (the HTML pages, in tests).
set -euo pipefail
need=()
dpkg -s libopencv-dev >/dev/null 2>&1 || need+=(libopencv-dev)
dpkg -s libopencv-contrib-dev >/dev/null 2>&1 || need+=(libopencv-contrib-dev)
dpkg -s clang >/dev/null 2>&1 || need+=(clang)
dpkg -s libclang-dev >/dev/null 2>&1 || need+=(libclang-dev)
dpkg -s openimageio-tools >/dev/null 2>&1 || need+=(openimageio-tools)
dpkg -s python3-opencv >/dev/null 2>&1 || need+=(python3-opencv)
dpkg -s python3-numpy >/dev/null 2>&1 || need+=(python3-numpy)
# EXIF as other tools write it (tests/exif.rs): Python's piexif and exiftool
dpkg -s python3-piexif >/dev/null 2>&1 || need+=(python3-piexif)
dpkg -s libimage-exiftool-perl >/dev/null 2>&1 || need+=(libimage-exiftool-perl)
# swatch submit / watch --executor slurm: the Slurm clients, and for tests/slurm.rs and
# benches/slurm.rs a one-node cluster on this machine (slurmctld, slurmd, munge)
dpkg -s slurm-wlm >/dev/null 2>&1 || need+=(slurm-wlm)
dpkg -s slurm-client >/dev/null 2>&1 || need+=(slurm-client)
dpkg -s munge >/dev/null 2>&1 || need+=(munge)
# the benchmark's speed-against-error plot draws its text with DejaVu Sans
dpkg -s fonts-dejavu-core >/dev/null 2>&1 || need+=(fonts-dejavu-core)
# tests/report.rs loads outbox/index.html and report.html in headless Chromium
dpkg -s chromium >/dev/null 2>&1 || need+=(chromium)
# The exports' real consumers (tests/export.rs; each test skips when its tool is missing):
# Blender (headless Cycles render of material.gltf), and under /opt/swatch-tools (or
# $SWATCH_TOOLS) the Khronos glTF-Validator (npm gltf-validator, with Debian's nodejs/npm) and
# a Python venv with usd-core and MaterialX (PyPI).
dpkg -s blender >/dev/null 2>&1 || need+=(blender)
command -v node >/dev/null 2>&1 || need+=(nodejs)
command -v npm >/dev/null 2>&1 || need+=(npm)
dpkg -s python3-venv >/dev/null 2>&1 || need+=(python3-venv)
if [ ${#need[@]} -gt 0 ]; then
  echo "installing: ${need[*]}"
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi
TOOLS="${SWATCH_TOOLS:-/opt/swatch-tools}"
SUDO=""
[ "$(id -u)" -ne 0 ] && [ ! -w "$(dirname "$TOOLS")" ] && SUDO="sudo"
$SUDO mkdir -p "$TOOLS"
if [ ! -f "$TOOLS/node_modules/gltf-validator/package.json" ]; then
  echo "installing: npm gltf-validator into $TOOLS"
  $SUDO npm install --silent --no-audit --no-fund --prefix "$TOOLS" gltf-validator
fi
if ! "$TOOLS/venv/bin/python" -c "import pxr, MaterialX" >/dev/null 2>&1; then
  echo "installing: usd-core and materialx into $TOOLS/venv"
  [ -x "$TOOLS/venv/bin/python" ] || $SUDO /usr/bin/python3 -m venv "$TOOLS/venv"
  $SUDO "$TOOLS/venv/bin/pip" install --quiet usd-core materialx
fi
