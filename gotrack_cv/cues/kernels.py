"""Compiled kernels of the tracker's hot path: the region cue's correspondence lines and the edge
cue's search (docs/METHOD.md, section Joint pose fit), with numba when it is installed.

Each kernel computes exactly what the NumPy formulas of :mod:`gotrack_cv.cues.region` and
:mod:`gotrack_cv.cues.edges` compute, operation for operation in the same floating-point order
(NumPy's sums of fewer than 8 values run left to right, of 8 to 128 values over 8 partial sums,
:func:`_pairwise`), so the tracker's poses do not change with them (tests/test_cue_kernels.py
compares both paths).  What they save is NumPy's per-call cost: a tracked frame makes a few
hundred small-array operations, each a few microseconds of dispatch around a few hundred values.

numba is optional (``pip install gotrack_cv[fast]``): without it, or with ``GOTRACK_CV_NUMBA=0``,
:data:`ENABLED` is False and the cues run their NumPy formulas.  Compiled kernels are cached on
disk in ``$GOTRACK_CV_CACHE/numba`` (default ``~/.cache/gotrack_cv/numba``; numba's own
``NUMBA_CACHE_DIR`` wins when set before the first import of numba), so only a process that
finds no cache pays the compile (benchmarks/profile_speed.py measures it); a cache folder that
cannot be written (a read-only install, a read-only home) compiles in memory per process instead.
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
