"""The kernels of the region and edge cues (the tracker's hot path: their vectorised NumPy formulas
and the compiled ones of gotrack_cv.cues.kernels, when numba is installed) give exactly what the
plain formulas give, on a generated image: a change that speeds them up must not change what they
compute."""
import cv2
import numpy as np
import pytest

from gotrack_cv.core.camera import Camera
from gotrack_cv.core.geometry import perturb_pose
from gotrack_cv.core.imgops import sample_bilinear
from gotrack_cv.cues import kernels
from gotrack_cv.cues.base import Frame
from gotrack_cv.cues.edges import EdgeModality, EdgeParams
from gotrack_cv.cues.region import RegionModality, RegionParams
from scenes import orange_box

CAM = Camera([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], 640, 480)


@pytest.fixture(params=["numpy", "compiled"])
def path(request, monkeypatch):
    """Each test runs with the cues' NumPy formulas and with the compiled kernels."""
    if request.param == "numpy":
        monkeypatch.setattr(kernels, "get", lambda: None)
    elif kernels.get() is None:
        pytest.skip("numba is not installed (pip install gotrack_cv[fast])")
    return request.param


@pytest.fixture(scope="module")
def scene():
    _, orange, img, pose = orange_box(CAM)
    return orange, cv2.GaussianBlur(img, (3, 3), 0), pose


def _sample(img, c, n, offsets):
    H, W = img.shape[:2]
    x = np.rint(c[:, :1] + offsets[None] * n[:, :1]).astype(int)
    y = np.rint(c[:, 1:] + offsets[None] * n[:, 1:]).astype(int)
    inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
    return img[np.clip(y, 0, H - 1), np.clip(x, 0, W - 1)], inside


def _posterior(region, bins, ln, scale):
    """The contour posterior's (mean, sigma) per valid line, written out as in SRT3D."""
    p = region.params
    F, D = p.function_length, p.distribution_length
    L, s = F + D - 1, scale
    v, inside = _sample(bins, ln.c, ln.n, np.arange(L * s) + 0.5 - L * s / 2)
    pf = ((region.hist_f + 1e-6) / (region.hist_f + region.hist_b + 2e-6)).astype(np.float32)[v]
    mid = slice((L * s) // 2 - (F * s) // 2, (L * s) // 2 + (F * s) // 2)
    valid = inside[:, mid].all(1)
    pf = np.clip(np.where(inside, pf, 0.5)[valid], 1e-4, 1 - 1e-4).reshape(-1, L, s)
    seg = 1.0 / (1.0 + np.exp(-np.clip(np.log(pf / (1 - pf)).sum(2), -30, 30)))
    log_post = np.zeros((len(seg), D))
    for o in range(F):
        h = region._step[o]
        log_post += np.log(h * seg[:, o:o + D] + (1 - h) * (1 - seg[:, o:o + D]))
    post = np.exp(log_post - log_post.max(1, keepdims=True))
    post /= post.sum(1, keepdims=True)
    pos = (np.arange(D) - (D - 1) / 2) * s
    mean = post @ pos
    var = post @ pos ** 2 - mean ** 2
    return mean, np.sqrt(np.maximum(var, 0) + (p.min_sigma_px * s) ** 2)


def test_region_lines_and_score_match_the_plain_formulas(scene, path):
    model, img, pose = scene
    region = RegionModality(model, CAM, RegionParams(viewpoints=300, reuse_crop=True))
    frame = Frame(img, CAM)
    region.start(frame, perturb_pose(pose, np.random.default_rng(0), 4.0, 4.0))
    rng = np.random.default_rng(1)
    for k, T in enumerate([pose] + [perturb_pose(pose, rng, 6.0, 6.0) for _ in range(3)]):
        if k == 2:
            region.learn(frame, T, 0.5)   # new histograms: the kernels must follow them
        crop, bins = region._binned(frame, T)
        ln = region._lines_at(T, crop)
        for s in (1, 2, 4, 8):
            assert region.prepare(frame, T, s) > 50
            mean, sigma = _posterior(region, bins, ln, s)
            assert np.array_equal(region.lines.mean, mean) and np.array_equal(region.lines.sigma, sigma)
        k6 = region.params.score_px
        v, inside = _sample(bins, ln.c, ln.n, np.r_[-np.arange(k6, 0, -1) + 0.5, np.arange(k6) + 0.5])
        ok = inside.all(1)
        pf = ((region.hist_f + 1e-6) / (region.hist_f + region.hist_b + 2e-6)).astype(np.float32)[v[ok]]
        want = float(np.clip(pf[:, :k6].mean(1) - pf[:, k6:].mean(1), 0, 1).mean() * ok.mean())
        assert region.score(frame, T) == want


def test_edge_search_matches_the_plain_formulas(scene, path):
    model, img, pose = scene
    edges = EdgeModality(model, CAM, EdgeParams(contour="views", viewpoints=300, search=6, min_contrast=12.0))
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    rng = np.random.default_rng(2)
    for T in [pose] + [perturb_pose(pose, rng, 3.0, 5.0) for _ in range(3)]:
        frame = Frame(grey, CAM, roi=edges.roi_around(T, 30))
        edges.prepare(frame, T)
        _, uv, n = edges._samples_at(T)
        for scale in (1.0, 2.0):
            d, found = edges.search(frame, uv, n, scale)
            # the plain formulas: (N, S, 2) samples, the nearest aligned, strong, peaked edge
            p = edges.params
            offs = np.arange(-p.search, p.search + 1) * scale
            q = uv[:, None, :] - edges.offset(frame) + offs[None, :, None] * n[:, None, :]
            g = sample_bilinear(edges.gradients(frame, scale), q[..., 0].ravel(), q[..., 1].ravel(),
                                cv2.BORDER_CONSTANT).reshape(len(uv), len(offs), 2)
            along = np.abs((g * n[:, None, :]).sum(2))
            aligned = along >= np.cos(np.radians(p.orient_deg)) * np.linalg.norm(g, axis=2)
            strong = along >= np.maximum(p.min_contrast, p.relative_peak * along.max(1, keepdims=True))
            peak = np.ones_like(aligned)
            peak[:, 1:] &= along[:, 1:] >= along[:, :-1]
            peak[:, :-1] &= along[:, :-1] >= along[:, 1:]
            cand = aligned & strong & peak
            k = np.argmin(np.where(cand, np.abs(offs)[None], np.inf), axis=1)
            kk = np.clip(k, 1, len(offs) - 2)
            a, b, c = (along[np.arange(len(uv)), kk + j] for j in (-1, 0, 1))
            den = a - 2 * b + c
            sub = np.where((k == kk) & (np.abs(den) > 1e-9), 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0)
            assert found.sum() > 0.3 * len(found)
            assert np.array_equal(found, cand.any(1))
            assert np.array_equal(d, offs[k] + np.clip(sub, -0.5, 0.5) * scale)


def _plain(fn, *args):
    """``fn(*args)`` on the NumPy formulas (the compiled kernels switched off meanwhile)."""
    get, kernels.get = kernels.get, lambda: None
    try:
        return fn(*args)
    finally:
        kernels.get = get


def test_jacobians_and_point_residuals_match_the_plain_formulas(path):
    """Projection Jacobians (against central differences of the projection under apply_update,
    and exactly against the NumPy formula), their products with line normals and the point cue's
    Huber-weighted reprojection residuals (written out), on random points, one behind the camera."""
    from gotrack_cv.cues.base import normal_jacobian, projection_jacobian
    from gotrack_cv.cues.points import PointModality
    from gotrack_cv.fit.optimize import apply_update
    rng = np.random.default_rng(3)
    K = CAM.K
    for N in (1, 7, 300):
        X = rng.normal(0, 40, (N, 3))
        pose = np.eye(4)
        pose[:3, 3] = [5.0, -3.0, 600.0]
        center = rng.normal(0, 5, 3)                  # the rotation pivot, model coordinates
        P, c = X + pose[:3, 3], center + pose[:3, 3]
        J = projection_jacobian(P, c, K)
        assert np.array_equal(J, _plain(projection_jacobian, P, c, K))
        for j in range(6):
            e = np.zeros(6)
            e[j] = 1e-6
            uv = [CAM.project(X @ T[:3, :3].T + T[:3, 3]) for T in (apply_update(pose, s * e, center) for s in (1, -1))]
            np.testing.assert_allclose(J[:, :, j], (uv[0] - uv[1]) / 2e-6, rtol=1e-4, atol=1e-3)
        n = rng.normal(size=(N, 2))
        assert np.array_equal(normal_jacobian(P, c, K, n), (n[:, :, None] * J).sum(1))
        x = CAM.project(P) + rng.normal(0, 3, (N, 2))
        X[0, 2] = -700.0   # behind the camera: weight 0
        mod = PointModality(K, X, x, rng.uniform(0.5, 1, N), sigma_px=1.5, huber_px=2.0)
        mod.center = center
        res = mod.residuals(pose)
        P = X + pose[:3, 3]
        front = P[:, 2] > 1e-9
        uv = P[:, :2] / np.where(front, P[:, 2], 1.0)[:, None] * K[[0, 1], [0, 1]] + K[:2, 2]
        r = (uv - x) / 1.5
        e = np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2)
        w = np.where(e <= 2.0 / 1.5, 1.0, (2.0 / 1.5) / np.maximum(e, 1e-12)) * mod.pw * front
        assert np.array_equal(res.r, r.ravel()) and np.array_equal(res.w, np.repeat(w, 2)) and res.w[0] == 0
        assert np.array_equal(res.J, (_plain(projection_jacobian, P, c, K) / 1.5).reshape(-1, 6))


RUN_CUES = ("import sys, numpy as np\n"
            "from gotrack_cv.cues import kernels\n"
            "from gotrack_cv.cues.base import projection_jacobian\n"
            "J = projection_jacobian(np.full((5, 3), 500.0), np.zeros(3), np.eye(3) * 600)\n"
            "print(kernels.get() is not None, 'numba' in sys.modules, getattr(kernels.get(), 'CACHED', None))\n")


def _run(env):
    import os
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-c", RUN_CUES], env={**os.environ, **env}, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.split()


def test_switched_off_kernels_never_import_numba():
    assert _run({"GOTRACK_CV_NUMBA": "0"}) == ["False", "False", "None"]


@pytest.mark.slow
def test_kernels_work_when_their_cache_folder_cannot_be_written(tmp_path):
    """A read-only install or home: the kernels compile in memory (no cache, no error)."""
    if kernels.get() is None:
        pytest.skip("numba is not installed")
    (tmp_path / "file").write_text("")
    assert _run({"NUMBA_CACHE_DIR": str(tmp_path / "file" / "cache")}) == ["True", "True", "False"]
