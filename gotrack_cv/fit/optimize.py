"""One robust pose fit over several cues (docs/METHOD.md, section Joint pose fit).

Every cue (2D-3D points moved by flow, colour statistics along the contour, edges...) is a
:class:`Modality` that linearises its residuals at a pose; :func:`fit` sums their weighted normal
equations and takes damped Gauss-Newton steps, with a Tikhonov prior that pulls the update towards
the start pose, as ICG (Stoiber et al., "Iterative Corresponding Geometry", CVPR 2022) does.

Update convention, used by every cue: ``theta`` (6,) is a rotation vector (rad) about the object's
centre, in camera axes, followed by a translation (camera axes, model units)::

    c = R @ center + t;   R' = dR @ R;   t' = dR @ (t - c) + c + dt

Rotating about the object's centre rather than the camera's origin keeps rotation and translation
nearly decoupled, so the prior's two scales mean what they say.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..cues.points import PointModality


_DIAG = np.diag_indices(6)


def apply_update(pose: np.ndarray, theta, center_model) -> np.ndarray:
    """``pose`` moved by ``theta`` (see the module docstring); returns a new 4x4 pose."""
    theta = np.asarray(theta, np.float64)
    R, t = pose[:3, :3], pose[:3, 3]
    c = R @ np.asarray(center_model, np.float64) + t
    dR = cv2.Rodrigues(theta[:3])[0]
    out = np.eye(4)
    out[:3, :3] = dR @ R
    out[:3, 3] = dR @ (t - c) + c + theta[3:]
    return out


@dataclass
class FitParams:
    """Settings of :func:`fit`."""

    iterations: int = 3            # Gauss-Newton steps
    damping: float = 1e-3          # Levenberg-Marquardt damping, relative to the Hessian's diagonal
    step_rot: float = 0.0          # Tikhonov damping of each step's rotation (1 / rad^2), as ICG's
    step_trans: float = 0.0        # ... and translation (1 / diameter^2): tames weakly observed directions
    prior_rot: float = 0.0         # Tikhonov prior pulling the total update back to the start (1 / rad^2)
    prior_trans: float = 0.0       # ... and its translation part (1 / diameter^2)
    max_step_rot_deg: float = 10.0  # steps are clipped to this rotation (deg) ...
    max_step_trans: float = 0.1    # ... and this translation (fraction of the object diameter)
    stop_rot_deg: float = 0.01     # stop when a step is smaller than this rotation (deg) ...
    stop_trans: float = 1e-4       # ... and this translation (fraction of the object diameter)
    final_cost: bool = True        # evaluate the cost at the final pose (one more linearisation of every cue)


@dataclass
class FitResult:
    """Outcome of :func:`fit`: ``pose``, weighted squared cost at the start and at the end (the
    last linearisation's when ``final_cost`` is off),
    ``iterations`` run, ``information`` = the 6x6 Gauss-Newton Hessian at the end (its smallest
    eigenvalues show the directions the cues leave unconstrained), ``n_residuals`` used."""

    pose: np.ndarray
    cost_start: float = 0.0
    cost: float = 0.0
    iterations: int = 0
    information: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    n_residuals: int = 0


def normal_equations(modalities, pose) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Sum over cues of (J^T W J, J^T W r, r^T W r, count), each scaled by the cue's weight."""
    H, g, cost, n = np.zeros((6, 6)), np.zeros(6), 0.0, 0
    for m in modalities:
        res = m.residuals(pose)
        if not len(res):
            continue
        w = res.w * m.weight
        Jw = res.J * w[:, None]
        H += Jw.T @ res.J
        g += Jw.T @ res.r
        cost += float(w @ (res.r ** 2))
        n += int((w > 0).sum())
    return H, g, cost, n


def fit(modalities, pose, center_model, diameter: float, params: FitParams | None = None) -> FitResult:
    """Damped Gauss-Newton over the sum of the cues' residuals, from ``pose``.

    ``center_model`` is the object's centre (model coordinates, the rotation pivot); ``diameter``
    scales the step limits and stop tests.  Never returns a non-finite pose: a step that is not
    finite ends the fit at the last finite pose.
    """
    p = params or FitParams()
    pose = np.asarray(pose, np.float64).copy()
    center = np.asarray(center_model, np.float64)
    for m in modalities:
        if isinstance(m, PointModality):
            m.center = center
    d2 = max(diameter, 1e-12) ** 2
    prior = np.diag([p.prior_rot] * 3 + [p.prior_trans / d2] * 3)
    damp = np.diag([p.step_rot] * 3 + [p.step_trans / d2] * 3)
    out = FitResult(pose.copy())
    total = np.zeros(6)  # the update so far: the prior pulls it back towards the start pose
    for it in range(p.iterations):
        H, g, cost, n = normal_equations(modalities, pose)
        if it == 0:
            out.cost_start = cost
        out.cost, out.information, out.n_residuals = cost, H, n
        if n == 0:
            break
        A = H + prior + damp
        A[_DIAG] += p.damping * np.maximum(H[_DIAG], 1e-12)
        try:
            step = -np.linalg.solve(A, g + prior @ total)
        except np.linalg.LinAlgError:
            break
        if not np.isfinite(step).all():
            break
        w, v = step[:3], step[3:]
        rot = math.sqrt(w.dot(w))
        max_rot = np.radians(p.max_step_rot_deg)
        if rot > max_rot:
            step[:3] *= max_rot / rot
        tr = math.sqrt(v.dot(v))
        max_tr = p.max_step_trans * diameter
        if tr > max_tr:
            step[3:] *= max_tr / tr
        pose = apply_update(pose, step, center)
        total += step
        out.pose, out.iterations = pose.copy(), it + 1
        if np.degrees(math.sqrt(w.dot(w))) < p.stop_rot_deg and math.sqrt(v.dot(v)) < p.stop_trans * diameter:
            break
    if out.iterations and p.final_cost:
        out.cost = normal_equations(modalities, out.pose)[2]
    return out
