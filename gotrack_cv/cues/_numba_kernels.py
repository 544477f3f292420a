"""The numba kernels of :mod:`gotrack_cv.cues.kernels` (imported on first use only: importing
numba costs about a second).  Each follows its NumPy formula operation for operation."""
import math

import numba
import numpy as np

from .kernels import cache_enabled

CACHED = cache_enabled()  # compiled kernels stored on disk
_jit = numba.njit(cache=CACHED, nogil=True, error_model="numpy")


@_jit
def _pairwise(a):
    """``a.sum()`` of a 1D float array as NumPy adds it: left to right below 8 values, else
    over 8 interleaved partial sums combined pairwise, then the remainder (up to 128 values)."""
    n = len(a)
    if n < 8:  # 0 + a[0] + a[1] ...: the same as from a[0] (up to the sign of a zero)
        res = a[0]
        for i in range(1, n):
            res += a[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    m = n - n % 8
    for i in range(8, m, 8):
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(m, n):
        res += a[i]
    return res


@_jit
def region_segments(bins, c, n, L, s, F, lut):
    """Correspondence lines' segment log odds: (N, L) float32, the sum over each segment of
    ``s`` samples of ``lut[bins]`` at ``c + offset * n`` (nearest pixel; samples outside
    ``bins`` count 0), and (N,) bool: the line's central ``F`` segments lie in ``bins``."""
    H, W = bins.shape
    N = len(c)
    Ls = L * s
    half = Ls / 2
    lo, hi = Ls // 2 - (F * s) // 2, Ls // 2 + (F * s) // 2
    out = np.empty((N, L), np.float32)
    valid = np.ones(N, np.bool_)
    buf = np.empty(s, np.float32)
    for i in range(N):
        cx, cy, nx, ny = c[i, 0], c[i, 1], n[i, 0], n[i, 1]
        for j in range(L):
            for k in range(s):
                o = (j * s + k) + 0.5 - half
                x = int(np.rint(cx + o * nx))
                y = int(np.rint(cy + o * ny))
                if 0 <= x < W and 0 <= y < H:
                    buf[k] = lut[bins[y, x]]
                else:
                    buf[k] = 0.0
                    if lo <= j * s + k < hi:
                        valid[i] = False
            out[i, j] = _pairwise(buf)
    return out, valid


@_jit
def region_posterior(seg, step, D):
    """(M, D) posterior over the ``D`` contour positions of each line from its (M, L) float32
    segment foreground probabilities ``seg`` and the smoothed step ``step`` (F,)."""
    M = seg.shape[0]
    F = len(step)
    post = np.empty((M, D))
    row = np.empty(D)
    for i in range(M):
        for d in range(D):
            acc = 0.0
            for o in range(F):
                h = step[o]
                sf = seg[i, o + d]
                acc += math.log(h * np.float64(sf) + (1 - h) * np.float64(np.float32(1.0) - sf))
            row[d] = acc
        top = row.max()
        for d in range(D):
            row[d] = math.exp(row[d] - top)
        total = _pairwise(row)
        for d in range(D):
            post[i, d] = row[d] / total
    return post


@_jit
def edge_pick(sx, sy, nx, ny, offs, cos_t, min_contrast, relative_peak, scale):
    """Signed distance along each of N search lines to the nearest qualifying edge (N,) and
    whether one was found (N,) bool, from the (S, N) float32 gradient samples ``sx``, ``sy``
    (the rule of :meth:`gotrack_cv.cues.edges.EdgeModality.search`)."""
    S, N = sx.shape
    d = np.empty(N)
    found = np.zeros(N, np.bool_)
    along = np.empty(S)
    ok = np.empty(S, np.bool_)
    for i in range(N):
        top = -np.inf
        for k in range(S):
            gx, gy = sx[k, i], sy[k, i]
            a = abs(np.float64(gx) * nx[i] + np.float64(gy) * ny[i])
            along[k] = a
            ok[k] = a >= cos_t * np.float64(np.float32(math.sqrt(gx * gx + gy * gy)))
            top = max(top, a)
        thr = max(min_contrast, relative_peak * top)
        best, kbest = np.inf, 0
        for k in range(S):
            a = along[k]
            if ok[k] and a >= thr and (k == 0 or a >= along[k - 1]) and (k == S - 1 or a >= along[k + 1]):
                found[i] = True
                if abs(offs[k]) < best:
                    best, kbest = abs(offs[k]), k
        kk = min(max(kbest, 1), S - 2)
        sub = 0.0
        if kbest == kk:
            a, b, cc = along[kk - 1], along[kk], along[kk + 1]
            den = a - 2 * b + cc
            if abs(den) > 1e-9:
                sub = 0.5 * (a - cc) / den
        d[i] = offs[kbest] + min(max(sub, -0.5), 0.5) * scale
    return d, found


@_jit
def projection_jacobian(P, c, fx, fy):
    """(N, 2, 6) d(u, v) / d theta of camera points ``P`` (:func:`gotrack_cv.cues.base.projection_jacobian`)."""
    N = len(P)
    J = np.empty((N, 2, 6))
    for i in range(N):
        _projection_row(P, c, fx, fy, i, J[i])
    return J


@_jit
def normal_jacobian(P, c, fx, fy, n):
    """(N, 6): ``n[i] . J_i`` of each point's projection Jacobian (the einsum of the line cues)."""
    N = len(P)
    out = np.empty((N, 6))
    Ji = np.empty((2, 6))
    for i in range(N):
        _projection_row(P, c, fx, fy, i, Ji)
        for j in range(6):
            out[i, j] = n[i, 0] * Ji[0, j] + n[i, 1] * Ji[1, j]
    return out


@_jit
def _projection_row(P, c, fx, fy, i, J):
    X, Y, Z = P[i, 0], P[i, 1], max(P[i, 2], 1e-9)
    Z2 = Z ** 2
    a, b = fx / Z, -fx * X / Z2
    cc, d = fy / Z, -fy * Y / Z2
    q0, q1, q2 = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
    J[0, 0] = q1 * b
    J[0, 1] = q2 * a - q0 * b
    J[0, 2] = -q1 * a
    J[1, 0] = q1 * d - q2 * cc
    J[1, 1] = -q0 * d
    J[1, 2] = q0 * cc
    J[0, 3], J[0, 4], J[0, 5] = a, 0.0, b
    J[1, 3], J[1, 4], J[1, 5] = 0.0, cc, d


@_jit
def point_residuals(P, c, x, fx, fy, cx, cy, sigma, huber, pw):
    """Reprojection residuals (2N,), Jacobian (2N, 6) and Huber weights (2N,) of camera points
    ``P`` against pixels ``x`` (:meth:`gotrack_cv.cues.points.PointModality.residuals`)."""
    N = len(P)
    r = np.empty(2 * N)
    J = np.empty((2 * N, 6))
    w = np.empty(2 * N)
    Ji = np.empty((2, 6))
    for i in range(N):
        front = P[i, 2] > 1e-9
        Z = P[i, 2] if front else 1.0
        r0 = ((P[i, 0] / Z) * fx + cx - x[i, 0]) / sigma
        r1 = ((P[i, 1] / Z) * fy + cy - x[i, 1]) / sigma
        _projection_row(P, c, fx, fy, i, Ji)
        for j in range(6):
            J[2 * i, j] = Ji[0, j] / sigma
            J[2 * i + 1, j] = Ji[1, j] / sigma
        e = math.sqrt(r0 * r0 + r1 * r1)
        h = 1.0 if e <= huber else huber / max(e, 1e-12)
        wi = (h * pw[i]) * (1.0 if front else 0.0)
        r[2 * i], r[2 * i + 1], w[2 * i], w[2 * i + 1] = r0, r1, wi, wi
    return r, J, w


def warm_up() -> None:
    """Call every kernel once with the argument types the cues pass (compiling, or loading from
    the disk cache, what a tracked frame needs)."""
    bins = np.zeros((64, 64), np.int32)
    c, n = np.full((50, 2), 32.0), np.zeros((50, 2))
    n[:, 0] = 1.0
    region_segments(bins, c, n, 18, 2, 8, np.zeros(4096, np.float32))
    region_posterior(np.full((50, 18), 0.5, np.float32), np.linspace(0.9, 0.1, 8), 11)
    g = np.ones((15, 50), np.float32)
    edge_pick(g, g, n[:, 0], n[:, 1], np.arange(-7, 8.0), 0.7, 12.0, 0.3, 1.0)
    P = np.full((50, 3), 500.0)
    projection_jacobian(P, P[0], 600.0, 600.0)
    normal_jacobian(P, P[0], 600.0, 600.0, n)
    point_residuals(P, P[0], c, 600.0, 600.0, 320.0, 240.0, 1.0, 2.0, np.ones(50))
