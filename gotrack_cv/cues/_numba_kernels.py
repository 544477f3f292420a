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
