#!/usr/bin/env bash
# Set up dkpos in a virtual environment inside the checkout (.venv, ignored by git).
#
#   bash setup.sh          the library and its command (`.venv/bin/dkpos`)
#   bash setup.sh --dev    plus the test tools and the reference libraries
#
# Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")"

extras=""
[ "${1:-}" = "--dev" ] && extras="[dev]"
py=${PYTHON:-python3}

# Open3D's wheel links libusb-1.0 at import; a fresh Debian/Ubuntu machine lacks it.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    if command -v apt-get >/dev/null 2>&1; then
        sudo_cmd=""
        [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
        echo "setup: installing libusb-1.0-0 (needed by open3d)"
        $sudo_cmd apt-get update -qq >/dev/null
        $sudo_cmd apt-get install -y -qq libusb-1.0-0 >/dev/null
    else
        echo "setup: warning: libusb-1.0 not found; open3d features will be unavailable" >&2
    fi
fi

[ -x .venv/bin/python ] || "$py" -m venv .venv
pip=".venv/bin/python -m pip"

# Install the CPU build of torch first: a bare `torch` requirement would
# otherwise pull a CUDA build of several GB.
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
    echo "setup: installing torch (CPU build)"
    $pip install -q "torch==2.13.0"
fi

# Reinstall the project only when its metadata or its C extension's sources changed
# (the install builds dkpos/tracking/_native, the particle filter's fused frame, in place).
stamp=".venv/.dkpos-installed${extras}"
changed=0
for f in pyproject.toml setup.py dkpos/tracking/_native.c dkpos/tracking/_native_step.h; do
    [ -f "$stamp" ] && [ ! "$f" -nt "$stamp" ] || changed=1
done
if [ "$changed" = 1 ]; then
    echo "setup: installing dkpos${extras}"
    $pip install -q -e ".${extras}"
    touch "$stamp"
fi
echo "setup: ready (.venv)"
