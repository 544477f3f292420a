#!/usr/bin/env bash
# Installs the system libraries Open3D needs (Debian/Ubuntu) and gotrack_cv with its test extra.
set -euo pipefail
cd "$(dirname "$0")"
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  # libusb-1.0-0: `import open3d` needs it; libgomp1: OpenMP runtime of open3d/onnxruntime
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 libgomp1 >/dev/null
fi
PY="${PYTHON:-python3}"
"$PY" -m pip install -q --upgrade pip
"$PY" -m pip install -q -e ".[test]"
echo "gotrack_cv installed: $("$PY" -c 'import gotrack_cv; print(gotrack_cv.__version__)')"
