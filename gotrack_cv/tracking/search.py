"""Where a lost object can be: the whole-image search of :class:`~gotrack_cv.tracking.track.TrackerGoTrack`
(docs/METHOD.md, section Tracking).

While the object is tracked, the region cue learns what its colours look like in this video (its
foreground and background histograms).  Once it is lost and not found near its last poses (it moved
while covered, or left the image and came back elsewhere), :class:`GlobalSearch` back-projects the
foreground histogram onto a reduced copy of the frame, averages that map over disks of the object's
last projected size and takes the strongest separated peaks as candidate places.  Each candidate
gives pose hypotheses: the object's centre on the ray through the peak at its last distance, with
the last good rotation kept turning as it turned before the loss, the last good rotation itself,
and the first turned by ``hypotheses_deg`` about each camera axis.  The
tracker fits each hypothesis with the region cue (its wide-basin schedule) and accepts one only when
its loss detector calls the result ok and, where the registration has seen the object in this
video, one registration step there is trusted: a search that finds a look-alike, or the
object turned the wrong way round, stays lost.

Opt-in (``SearchParams.network_every``): every few searching updates the GoTrack network
(``matcher="gotrack"``, its decoder ``network_kwargs["model"]``) registers the model from the
last good pose, and that pose is one more hypothesis, fitted and accepted the same way (issue 32:
the network survives offsets that classical flow does not).  One such registration costs far more than an
update's ``budget_ms`` (hundreds of ms on a CPU); it runs outside that budget.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.camera import Camera
from ..core.params import check_params
from ..cues.region import RegionModality
from ..pose.hypotheses import around
from ..pose.register import GoTrackRefiner


@dataclass
class SearchParams:
    """Settings of :class:`GlobalSearch` (one line per field)."""

    after: int = 2               # lost updates near the last poses before the whole image is searched
    radius_px: float = 6.0       # the frame is reduced so that the object's last radius spans this many px
    candidates: int = 3          # separated peaks of the foreground map kept per frame
    min_foreground: float = 0.2   # a peak's mean foreground probability over the object's disk, at least
    hypotheses_deg: float = 30.0  # each candidate also with the last rotation turned by this about each axis (0: last only)
    network_every: int = 0       # every this many searching updates (the first included) the GoTrack network's registration from the last good pose is a hypothesis too (0: off)
    network_iterations: int = 1  # ... with this many registrations, each from the last one's pose
    network_kwargs: dict = field(default_factory=dict)  # ... and these keyword arguments of the "gotrack" matcher (model=: a decoder ONNX; default: the shipped one)

    def __post_init__(self):
        check_params(self, at_least={"network_every": 0, "network_iterations": 1},
                     where="TrackerGoTrack.Params.recovery.search")


class GlobalSearch:
    """Candidate places of a lost object in a frame, and the pose hypotheses they give, one per call
    of :meth:`next` (a round robin over candidates and rotations, so that the work spreads over
    lost updates)."""

    def __init__(self, params: SearchParams | None = None):
        self.params = params or SearchParams()
        self._network: GoTrackRefiner | None = None  # the network's registrations (network()), built on first use
        self.reset()

    def reset(self) -> None:
        """Forget the hypotheses in turn (the object was found, or tracking restarted)."""
        self._turn = 0
        self._lut = None  # (hist_f, hist_b, foreground probability per colour bin) of foreground()

    def foreground(self, bgr: np.ndarray, region: RegionModality, scale: float) -> np.ndarray:
        """Foreground probability of every pixel of ``bgr`` reduced by ``scale``, from the region
        cue's learned histograms; a colour the object never showed reads ~0 (a uniform background
        prior instead of the learned background's absence).  The per-bin table is made once per
        pair of histograms (they do not change while the object is lost)."""
        small = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        hf, hb = region.hist_f, region.hist_b
        if self._lut is None or self._lut[0] is not hf or self._lut[1] is not hb:
            self._lut = hf, hb, (hf / (hf + hb + 1.0 / len(hf))).astype(np.float32)
        return self._lut[2][RegionModality._bins(small)]

    def candidates(self, bgr: np.ndarray, region: RegionModality, radius_px: float) -> list[tuple[float, float, float]]:
        """Up to ``candidates`` (x, y, mean foreground) in full-image pixels: peaks of the foreground
        map averaged over a disk of the object's projected radius ``radius_px``, at least one radius
        apart, strongest first."""
        p = self.params
        if region.hist_f is None or radius_px <= 0:
            return []
        scale = float(np.clip(p.radius_px / radius_px, 0.05, 1.0))
        fg = self.foreground(bgr, region, scale)
        r = max(int(round(radius_px * scale)), 1)
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)).astype(np.float32)
        mean = cv2.filter2D(fg, -1, disk / disk.sum(), borderType=cv2.BORDER_CONSTANT)
        peaks = (mean >= cv2.dilate(mean, disk.astype(np.uint8))) & (mean >= p.min_foreground)
        ys, xs = np.nonzero(peaks)
        order = np.argsort(-mean[ys, xs])
        out: list[tuple[float, float, float]] = []
        for i in order:
            x, y = (xs[i] + 0.5) / scale - 0.5, (ys[i] + 0.5) / scale - 0.5
            if all((x - a) ** 2 + (y - b) ** 2 > radius_px ** 2 for a, b, _ in out):
                out.append((float(x), float(y), float(mean[ys[i], xs[i]])))
            if len(out) >= p.candidates:
                break
        return out

    def hypotheses(self, last_good: np.ndarray, center: np.ndarray, camera: Camera, at,
                   turn: np.ndarray | None = None) -> list[np.ndarray]:
        """Poses with the model's ``center`` on the ray through pixel ``at`` at its distance in
        ``last_good``: with the rotation ``turn`` (3x3, camera frame) applied to the last good one
        (the motion it had, kept up while lost) and without, then the first turned by
        ``hypotheses_deg`` about each camera axis (:func:`gotrack_cv.pose.hypotheses.around`, the
        refiner's generator)."""
        c = last_good[:3, :3] @ center + last_good[:3, 3]
        ray = np.linalg.solve(camera.K, np.array([at[0], at[1], 1.0]))
        C = ray * (c[2] / ray[2])  # the centre's new place
        T = last_good.copy()
        T[:3, 3] += C - c
        return around(T, center, self.params.hypotheses_deg, turn)

    def network(self, bgr: np.ndarray, last_good: np.ndarray, refiner: GoTrackRefiner, searching: int):
        """The pose of ``network_iterations`` registrations of the GoTrack network from
        ``last_good`` in ``bgr`` (validated BGR), with ``refiner``'s registration settings but the
        matcher ``"gotrack"`` with ``network_kwargs``, on the ``searching``-th searching update
        (1, 1 + ``network_every``, ...); None on the others, when ``network_every`` is 0, or when
        its PnP fails."""
        p = self.params
        if p.network_every <= 0 or (searching - 1) % p.network_every:
            return None
        if self._network is None:
            self._network = refiner.with_matcher("gotrack", p.network_kwargs)
        reg = self._network.run(bgr, last_good, p.network_iterations)  # (a pose behind the camera: no registration)
        return reg.pose if reg.registration is not None else None

    def locate(self, bgr, region: RegionModality, last_good, center, radius: float, camera: Camera) -> list:
        """:meth:`candidates` for an object of bounding ``radius`` (model units) at the distance of
        ``last_good`` (none when that lies behind the camera): once per frame, for :meth:`next`."""
        z = (last_good[:3, :3] @ center + last_good[:3, 3])[2]
        return self.candidates(bgr, region, radius * camera.K[0, 0] / z) if z > 0 else []

    def next(self, found: list, last_good, center, camera: Camera, turn: np.ndarray | None = None):
        """The next pose hypothesis at the candidates ``found`` in this frame (:meth:`locate`):
        :meth:`hypotheses` of the strongest candidate first, then of the next one, ...; None when
        there is no candidate."""
        if not found:
            return None
        per = (2 if turn is not None else 1) + (6 if self.params.hypotheses_deg > 0 else 0)
        k = self._turn % (len(found) * per)
        self._turn += 1
        x, y, _ = found[k // per]
        return self.hypotheses(last_good, center, camera, (x, y), turn)[k % per]
