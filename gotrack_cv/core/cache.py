"""On-disk cache of per-mesh precomputations (sparse viewpoint models, onboarding templates, DINOv2
feature templates).

Files live in ``$GOTRACK_CV_CACHE/<kind>/`` (default ``~/.cache/gotrack_cv/<kind>/``), named
``<mesh content hash>-<parameters hash>.npz``, so an edited mesh or changed parameters never reuse a
stale file and meshes of the same content share their files whatever their names; beside them
``<mesh content hash>.name`` holds the names of the meshes that wrote them (for ``cache list``).  A corrupt or unreadable file is rebuilt with a warning; a
cache folder that cannot be written only costs the rebuild next time.  Files are compressed
``.npz``; the cache is bounded: after each write the least recently used files go until the
cache holds at most ``$GOTRACK_CV_CACHE_MAX_MB`` megabytes (default :data:`DEFAULT_MAX_MB`).
``gotrack-cv cache list`` / ``gotrack-cv cache clear`` show and empty it (:func:`entries`,
:func:`clear`).  Downloaded data (kind ``data``, the benchmarks' datasets) is neither counted nor
removed by the cap.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_MAX_MB = 1000.0  # default size cap of the cache (GOTRACK_CV_CACHE_MAX_MB)
KINDS = ("viewpoints", "templates", "dinov2_templates")  # kinds of cached precomputations (the cap, `list` and `clear` cover these)


def mesh_hash(model) -> str:
    """Content hash of a model's geometry and colours (not its name or file path)."""
    h = hashlib.sha1()
    for arr in (model.vertices, model.faces, model.vertex_colors, model.triangle_uvs, model.texture):
        h.update(b"-" if arr is None else np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def cache_root() -> Path:
    """``$GOTRACK_CV_CACHE``, else ``~/.cache/gotrack_cv``."""
    base = os.environ.get("GOTRACK_CV_CACHE")
    return Path(base) if base else Path.home() / ".cache" / "gotrack_cv"


def cache_dir(kind: str) -> Path:
    """The folder of one kind of cached data."""
    return cache_root() / kind


def max_bytes() -> float:
    """The size cap in bytes: ``$GOTRACK_CV_CACHE_MAX_MB`` megabytes (default :data:`DEFAULT_MAX_MB`)."""
    text = os.environ.get("GOTRACK_CV_CACHE_MAX_MB", "")
    try:
        mb = float(text) if text else DEFAULT_MAX_MB
    except ValueError:
        warnings.warn(f"GOTRACK_CV_CACHE_MAX_MB={text!r} is not a number; using {DEFAULT_MAX_MB:g}", stacklevel=3)
        mb = DEFAULT_MAX_MB
    return max(mb, 0.0) * 1e6


_NAMES: dict = {}  # mesh content hash -> the model's name, as cache_path saw it (save_arrays writes it down)


def cache_path(kind: str, model, params: dict, folder=None) -> Path:
    """``<folder or cache_dir(kind)>/<mesh hash>-<params hash>.npz``; ``params`` must be JSON-able."""
    key = hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:12]
    h = mesh_hash(model)
    _NAMES[h] = " ".join(str(getattr(model, "name", "") or "mesh").split())
    return Path(folder or cache_dir(kind)) / f"{h}-{key}.npz"


def _name_file(path: Path) -> Path:
    return path.with_name(path.name.split("-")[0] + ".name")


def _note_name(path: Path) -> None:
    """Add the name of the mesh whose hash starts ``path``'s name to its ``.name`` file."""
    name = _NAMES.get(path.name.split("-")[0])
    if not name:
        return
    f = _name_file(path)
    try:
        known = f.read_text().splitlines() if f.exists() else []
        if name not in known:
            f.write_text("\n".join(known + [name]) + "\n")
    except OSError:
        pass


def mesh_names(path: Path) -> list[str]:
    """The names of the meshes that wrote the cache file ``path`` (empty when unknown)."""
    try:
        return _name_file(Path(path)).read_text().splitlines()
    except OSError:
        return []


def load_arrays(path: Path) -> dict | None:
    """The arrays of a cache file, or None when it is missing or unreadable (with a warning).
    A hit marks the file as recently used (for the size cap)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # truncated, corrupt, not an npz: rebuild
        warnings.warn(f"cache file {path} is unreadable ({exc}); rebuilding it", stacklevel=3)
        return None
    try:
        os.utime(path)
    except OSError:
        pass
    return arrays


def save_arrays(path: Path, **arrays) -> None:
    """Write compressed and atomically (a temporary file, then a rename), then hold the cache to
    its size cap; a failure only warns."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)
        _note_name(path)
    except OSError as exc:
        warnings.warn(f"could not write the cache file {path}: {exc}", stacklevel=3)
        return
    enforce_cap(keep=path)


@dataclass
class CacheEntry:
    """One cache file: its ``kind`` (folder), ``path``, size in ``bytes`` and last use (``used``, epoch s)."""

    kind: str
    path: Path
    bytes: int
    used: float

    @property
    def mesh(self) -> str:
        """The name(s) of the mesh(es) of this content that wrote the file (``?`` when unknown)."""
        return ", ".join(mesh_names(self.path)) or "?"


def entries(root=None) -> list[CacheEntry]:
    """The cache files of every kind in :data:`KINDS` under ``root`` (default :func:`cache_root`),
    most recently used first."""
    out = []
    for kind in KINDS:
        for p in (Path(root or cache_root()) / kind).glob("*.npz"):
            try:
                st = p.stat()
            except OSError:  # removed meanwhile
                continue
            out.append(CacheEntry(kind, p, st.st_size, st.st_mtime))
    return sorted(out, key=lambda e: -e.used)


def clear(kind: str | None = None, root=None) -> tuple[int, int]:
    """Remove the cache files (of one ``kind``, else of all :data:`KINDS`): (files, bytes) removed."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f"cache kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    n = size = 0
    for e in entries(root):
        if kind is None or e.kind == kind:
            try:
                e.path.unlink()
            except OSError:
                continue
            n, size = n + 1, size + e.bytes
    for kind in KINDS:
        for f in (Path(root or cache_root()) / kind).glob("*.name"):
            if not any(f.parent.glob(f.stem + "-*.npz")):
                f.unlink(missing_ok=True)
    return n, size


def enforce_cap(keep: Path | None = None, root=None) -> int:
    """Remove the least recently used files until the cache holds at most :func:`max_bytes`
    (never ``keep``, the file just written); returns the number removed."""
    cap, files = max_bytes(), entries(root)
    total, removed = sum(e.bytes for e in files), 0
    for e in reversed(files):  # oldest first
        if total <= cap:
            break
        if keep is not None and e.path == Path(keep):
            continue
        try:
            e.path.unlink()
        except OSError:
            continue
        total, removed = total - e.bytes, removed + 1
    return removed


def describe(root=None) -> list[str]:
    """The lines ``gotrack-cv cache list`` prints: the folder, one line per file, the total and the cap."""
    files = entries(root)
    lines = [f"cache folder: {Path(root or cache_root())} (GOTRACK_CV_CACHE), cap {max_bytes() / 1e6:.0f} MB "
             "(GOTRACK_CV_CACHE_MAX_MB)"]
    for e in files:
        lines.append(f"  {e.kind:16s} {e.bytes / 1e6:8.2f} MB  {time.strftime('%Y-%m-%d %H:%M', time.localtime(e.used))}"
                     f"  {e.path.name}  mesh {e.mesh}")
    lines.append(f"{len(files)} files, {sum(e.bytes for e in files) / 1e6:.2f} MB")
    return lines
