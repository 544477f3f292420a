"""The on-disk cache: compact files, a size cap that removes the least recently used, list and clear."""
import os
import time

import numpy as np
import pytest

from gotrack_cv.core import cache
from gotrack_cv.cues.viewpoints import sparse_views


def test_viewpoint_cache_is_compact_and_reads_back_what_was_built(box, tmp_path, monkeypatch):
    monkeypatch.setenv("GOTRACK_CV_CACHE", str(tmp_path))
    built = sparse_views(box, 1000, 200, distance=7.0)  # the cues' defaults: 1000 views x 200 points
    files = list((tmp_path / "viewpoints").glob("*.npz"))
    assert len(files) == 1
    raw64 = sum(a.nbytes for a in (built.dirs, built.X, built.N, built.fg, built.bg))
    assert files[0].stat().st_size < raw64 / 3, (files[0].stat().st_size, raw64)  # was 12.8 MB for the box
    from gotrack_cv.cues import viewpoints
    viewpoints._VIEWS.clear()  # a new process: read from disk
    again = sparse_views(box, 1000, 200, distance=7.0)
    for name in ("dirs", "X", "N", "fg", "bg"):
        assert np.array_equal(getattr(again, name), getattr(built, name)), name  # a hit gives what a build gave
        assert getattr(again, name).dtype == np.float64


def test_size_cap_removes_the_least_recently_used(tmp_path, monkeypatch):
    monkeypatch.setenv("GOTRACK_CV_CACHE", str(tmp_path))
    rng = np.random.default_rng(0)
    paths = [tmp_path / "templates" / f"f{i}.npz" for i in range(4)]
    for i, p in enumerate(paths):
        cache.save_arrays(p, a=rng.random(12500))  # ~0.1 MB each, incompressible
        os.utime(p, (time.time() - 100 + i, time.time() - 100 + i))
    assert len(cache.entries()) == 4  # under the default cap
    cache.load_arrays(paths[0])  # used again: now the most recent of the four
    monkeypatch.setenv("GOTRACK_CV_CACHE_MAX_MB", "0.25")
    cache.save_arrays(tmp_path / "templates" / "new.npz", a=rng.random(12500))
    assert {e.path.name for e in cache.entries()} == {"new.npz", "f0.npz"}  # f1, f2, f3: least recently used
    assert sum(e.bytes for e in cache.entries()) <= 0.25e6


def test_clear_rejects_an_unknown_kind(tmp_path):
    with pytest.raises(ValueError, match="viewpoints, templates"):
        cache.clear("data", root=tmp_path)
