"""Compiled kernels of the tracker's hot path, with numba when it is installed: the region cue's
correspondence lines (sampling, segment log odds, contour posterior), the edge cue's search along
the normals, projection Jacobians and the point cue's residuals (docs/METHOD.md, section Joint pose
fit).

Each kernel (:mod:`gotrack_cv.cues._numba_kernels`) computes what the NumPy formulas of the cues
compute, operation for operation in the same floating-point order (NumPy's sums of fewer than 8
values run left to right, of 8 to 128 over 8 partial sums; matrix products stay in NumPy), so the
tracker's poses do not change with them (tests/test_cue_kernels.py compares both paths; on the
RBOT-like sequences the poses are bit-identical).  What they save is NumPy's per-call cost: a
tracked frame makes a few hundred operations on arrays of a few hundred values.

numba is optional (``pip install gotrack_cv[fast]``, ~210 MB with llvmlite): without it, or with
``GOTRACK_CV_NUMBA=0``, :func:`get` gives None and the cues run their NumPy formulas; numba is
imported on the first :func:`get` only (about a second).  Compiled kernels are cached on disk in
``$GOTRACK_CV_CACHE/numba`` (default ``~/.cache/gotrack_cv/numba``; a ``NUMBA_CACHE_DIR`` set
before wins), so only the first process on a machine compiles them (5-9 s; :func:`warm` lets one
process do it before worker processes start); a cache folder that cannot be written (a read-only
install or home) compiles in memory per process instead.  benchmarks/profile_speed.py measures
the win, the compile and the install size.
"""
from __future__ import annotations

import importlib.util
import os
import tempfile
import warnings
from pathlib import Path

from ..core.cache import cache_root


def cache_enabled() -> bool:
    """Whether numba (imported) can store compiled kernels: its ``NUMBA_CACHE_DIR`` folder can be
    created and written (no folder set: numba's own fallbacks decide)."""
    import numba
    folder = numba.config.CACHE_DIR
    if not folder:
        return True
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


ENABLED = (os.environ.get("GOTRACK_CV_NUMBA", "1").strip().lower() not in ("0", "false", "no", "off")
           and importlib.util.find_spec("numba") is not None)  # the cues use the kernels (else NumPy)
_impl = None


def get():
    """The compiled kernels (:mod:`gotrack_cv.cues._numba_kernels`, imported on the first call) or
    None: numba missing, switched off, or failing to import (a warning; the cues run NumPy)."""
    global _impl, ENABLED
    if _impl is None and ENABLED:
        os.environ.setdefault("NUMBA_CACHE_DIR", str(cache_root() / "numba"))
        try:
            from . import _numba_kernels
        except Exception as exc:  # a broken numba install must not break the cues
            warnings.warn(f"numba kernels unavailable ({type(exc).__name__}: {exc}); using NumPy", stacklevel=2)
            ENABLED = False
        else:
            _impl = _numba_kernels
    return _impl


def warm() -> bool:
    """Compile the kernels into the disk cache now when no process has (so that one process
    compiles them, e.g. before worker processes start, instead of each worker); True when it did.
    Costs nothing when they are switched off or already cached (numba is not even imported)."""
    if not ENABLED:
        return False
    folder = Path(os.environ.get("NUMBA_CACHE_DIR") or cache_root() / "numba")
    if any(folder.glob("**/_numba_kernels.*.nbi")):
        return False
    k = get()
    if k is None:
        return False
    k.warm_up()
    return True
