#!/usr/bin/env bash
# Make the project's virtual environment: system libraries Open3D needs (and the browser the web viewer's tests
# drive), then the pinned packages.
set -euo pipefail
py="${1:-python3.11}"; venv="${2:-.venv}"
if ! command -v "$py" >/dev/null 2>&1; then
  py=python3
  "$py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null \
    || { echo "error: Python 3.11 is needed (python3.11 not found, python3 is $(python3 --version 2>&1))"; exit 2; }
fi
# Open3D's wheel links libusb-1.0 and libgomp; VTK's off-screen rendering wants libGL/libEGL/OSMesa.
need=()
for lib in libusb-1.0.so.0:libusb-1.0-0 libgomp.so.1:libgomp1 libGL.so.1:libgl1 libEGL.so.1:libegl1 libOSMesa.so.8:libosmesa6 libXrender.so.1:libxrender1 libX11.so.6:libx11-6; do
  ldconfig -p 2>/dev/null | grep -q "${lib%%:*}" || need+=("${lib##*:}")
done
# The web viewer's tests (tests/test_web.py) drive Debian's chromium through its chromedriver (WebGL by SwiftShader).
# Installed when root; otherwise only a warning (those tests then skip, saying why; under CI=true they fail).
browser=()
for prog in chromium:chromium chromedriver:chromium-driver; do
  command -v "${prog%%:*}" >/dev/null 2>&1 || browser+=("${prog##*:}")
done
if [ ${#browser[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    need+=("${browser[@]}")
  else
    echo "setup: warning: ${browser[*]} missing (the web viewer's browser tests will skip): sudo apt-get install ${browser[*]}"
  fi
fi
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing system packages: ${need[*]}"
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "error: missing system packages ${need[*]}: run 'sudo apt-get install ${need[*]}' and retry"; exit 2
  fi
fi
[ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q -r requirements.txt
"$venv/bin/python" -m pip install -q --no-deps -e .
echo "setup: $venv is ready"
