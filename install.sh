#!/usr/bin/env bash
# Installs the system libraries Open3D needs (Debian/Ubuntu) and gotrack_cv with its test extra.
# PYTHON=/path/to/python picks the interpreter (default: python3; a virtualenv's python works too).
set -euo pipefail
cd "$(dirname "$0")"
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
PY="${PYTHON:-python3}"
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  # libusb-1.0-0: `import open3d` needs it; libgomp1: OpenMP runtime of open3d/onnxruntime
  pkgs="libusb-1.0-0 libgomp1"
  # a bare Debian python3 comes without pip
  "$PY" -m pip --version >/dev/null 2>&1 || pkgs="$pkgs python3-pip"
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $pkgs >/dev/null
fi
PIP_FLAGS=""
# Debian's own python3 is "externally managed" (PEP 668): install beside its packages anyway, as
# the README's two-command setup promises (use a virtualenv and PYTHON=... to avoid this)
if "$PY" -c 'import os, sys, sysconfig; sys.exit(0 if os.path.exists(os.path.join(sysconfig.get_paths()["stdlib"], "EXTERNALLY-MANAGED")) and sys.prefix == sys.base_prefix else 1)'; then
  PIP_FLAGS="--break-system-packages"
fi
"$PY" -m pip install -q $PIP_FLAGS -e ".[test]"
echo "gotrack_cv installed: $("$PY" -c 'import gotrack_cv; print(gotrack_cv.__version__)')"
