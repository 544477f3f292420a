"""Disk size of a fresh virtualenv with gotrack_cv's dependencies, with Open3D's full build
(``open3d``) and with its CPU-only build (``open3d-cpu``, Linux x86_64 only): the numbers in the
README's Quick start.

    python benchmarks/install_size.py [--keep DIR]

Each variant: ``python -m venv``, then ``pip install`` of setup.py's requirements and the test
extra with the Open3D package swapped; prints the venv's size and its largest packages (``du``).
Needs the package index and ~3 GB of free disk; takes a few minutes.
"""
import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REQUIREMENTS = ["opencv-contrib-python-headless>=4.8", "onnxruntime>=1.16", "numpy>=1.24", "scipy>=1.10",
                "scikit-image>=0.21", "tqdm>=4.60", "pytest>=7", "onnx>=1.15", "wheel"]  # setup.py, less Open3D


def du_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and not p.is_symlink()) / 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--keep", help="build the venvs in this folder and keep them (default: a temporary one)")
    args = ap.parse_args()
    root = Path(args.keep or tempfile.mkdtemp(prefix="gotrack_install_size_"))
    try:
        for o3d in ("open3d>=0.18", "open3d-cpu>=0.18"):
            venv = root / o3d.split(">")[0]
            subprocess.run([sys.executable, "-m", "venv", venv], check=True)
            py = venv / "bin" / "python"
            print(f"{o3d}: installing ...", flush=True)
            subprocess.run([py, "-m", "pip", "install", "-q", "--disable-pip-version-check", *REQUIREMENTS, o3d],
                           check=True)
            site = next((venv / "lib").glob("python*/site-packages"))
            sizes = sorted(((du_mb(p), p.name) for p in site.iterdir() if p.is_dir()), reverse=True)[:6]
            print(f"{o3d}: venv {du_mb(venv):.0f} MB; largest: " + ", ".join(f"{n} {s:.0f} MB" for s, n in sizes))
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
