"""On-disk cache of per-mesh precomputations (sparse viewpoint models, onboarding templates).

Files live in ``$GOTRACK_CV_CACHE/<kind>/`` (default ``~/.cache/gotrack_cv/<kind>/``), named by the
mesh's content hash and a hash of the parameters that produced them, so an edited mesh or changed
parameters never reuse a stale file.  A corrupt or unreadable file is rebuilt with a warning; a
cache folder that cannot be written only costs the rebuild next time.
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

import numpy as np


def mesh_hash(model) -> str:
    """Content hash of a model's geometry and colours (not its name or file path)."""
    h = hashlib.sha1()
    for arr in (model.vertices, model.faces, model.vertex_colors, model.triangle_uvs, model.texture):
        h.update(b"-" if arr is None else np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def cache_dir(kind: str) -> Path:
    """The folder of one kind of cached data."""
    base = os.environ.get("GOTRACK_CV_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "gotrack_cv") / kind


def cache_path(kind: str, model, params: dict, folder=None) -> Path:
    """``<folder or cache_dir(kind)>/<mesh hash>-<params hash>.npz``; ``params`` must be JSON-able."""
    key = hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return Path(folder or cache_dir(kind)) / f"{mesh_hash(model)}-{key}.npz"


def load_arrays(path: Path) -> dict | None:
    """The arrays of a cache file, or None when it is missing or unreadable (with a warning)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # truncated, corrupt, not an npz: rebuild
        warnings.warn(f"cache file {path} is unreadable ({exc}); rebuilding it", stacklevel=3)
        return None


def save_arrays(path: Path, **arrays) -> None:
    """Write atomically (a temporary file, then a rename); a failure only warns."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except OSError as exc:
        warnings.warn(f"could not write the cache file {path}: {exc}", stacklevel=3)
