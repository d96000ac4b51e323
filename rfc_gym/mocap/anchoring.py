"""Anchoring the root path to the supports: planted feet and hands that do not slide.

The clips' performers are not skeleton 08 (see :mod:`rfc_gym.mocap.supports`): their joint
angles on this body's bone lengths, with the *performer's* root path, move a foot or hand that is
on the floor. In the cartwheel's reference the standing left foot slides 0.16 m over frames 0–30
and the left hand 0.10 m over its support (34–42); the backflip's stances 0.03–0.16 m. A
simulated body cannot follow that: its planted foot holds (friction).

:func:`anchor_root_path` moves the root horizontally, frame by frame, by minus the mean horizontal
slide of the supports that are on the floor in both frames (the body origins of the feet and
hands that :func:`~rfc_gym.mocap.supports.detect_supports` flags as supports and whose lowest
point is within :data:`ANCHOR_HEIGHT` of the floor), so that a single support stays where it is;
without support (flight) the captured horizontal velocity is kept. The offset is smoothed over
time (Gaussian, :data:`ANCHOR_SIGMA` frames) so the root velocity has no jumps where supports
change. The joint angles, heights and orientations are untouched: the pose relative to the root
is the captured one, only the path is the one this body's limbs give (the cartwheel's then slides
0.05 m and 0.02 m, and is 6 % shorter). Two supports that slide apart (a widening stance) cannot
both be held by moving the root; their mean is.

Measured (BENCHMARKS.md): trained policies travel the anchored path more closely than the
captured one, and training on it leaves the learnt residual as large.

World frame, Z-up, metres.
"""

from __future__ import annotations

import mujoco
import numpy as np

from rfc_gym.mocap.supports import detect_supports, gaussian_smooth

#: Smoothing (Gaussian sigma, frames) of the horizontal root offset.
ANCHOR_SIGMA = 2.0
#: A support anchors the path only where its lowest point is this close to the floor (m).
ANCHOR_HEIGHT = 0.02


def support_slide(points: dict[str, np.ndarray], flags: dict[str, np.ndarray]) -> dict[str, float]:
    """Summed horizontal travel (m) of each support over the frame pairs it is down in both."""
    out = {}
    for n, p in points.items():
        both = flags[n][1:] & flags[n][:-1]
        step = np.linalg.norm(np.diff(p, axis=0), axis=1)
        out[n] = float(step[both].sum())
    return out


def _path_length(qpos: np.ndarray) -> float:
    """Length (m) of the root's horizontal path."""
    return float(np.linalg.norm(np.diff(qpos[:, 0:2], axis=0), axis=1).sum())


def anchor_root_path(model: mujoco.MjModel, qpos: np.ndarray, fps: float) -> tuple[np.ndarray, dict]:
    """The pose sequence (T, nq) with its root moved horizontally so that supports do not slide
    (see the module docstring); returns it and a report (slides before and after, m; the largest
    root offset, m; the change of the root's horizontal path length, fraction)."""
    qpos = np.array(qpos, dtype=np.float64)
    T = len(qpos)
    if T < 2:
        return qpos, {"anchored": False}
    sup = detect_supports(model, qpos, fps)
    # On the floor, not only near the body's lowest point (a foot swinging low is not planted).
    flags = {n: f & (sup["low"][n] < ANCHOR_HEIGHT) for n, f in sup["flags"].items()}
    # Horizontal body origins (ankle, wrist), not lowest points: the lowest corner of a sole box
    # jumps from corner to corner as the foot tilts by a degree.
    points = {n: o[:, 0:2] for n, o in sup["origin"].items()}
    before = support_slide(points, flags)
    step = np.zeros((T - 1, 2))
    for t in range(T - 1):
        down = [n for n in points if flags[n][t] and flags[n][t + 1]]
        if down:
            step[t] = -np.mean([points[n][t + 1] - points[n][t] for n in down], axis=0)
    offset = np.vstack([np.zeros((1, 2)), np.cumsum(step, axis=0)])
    offset = gaussian_smooth(offset, ANCHOR_SIGMA)
    offset -= offset[0]  # frame 0 stays where it was placed
    anchored = qpos.copy()
    anchored[:, 0:2] += offset
    # The whole body moves with the root: every support point by the same offset.
    after = support_slide({n: p + offset for n, p in points.items()}, flags)
    report = {
        "anchored": True,
        "support_slide_m": {n: round(v, 4) for n, v in before.items()},
        "support_slide_after_m": {n: round(v, 4) for n, v in after.items()},
        "max_root_offset_m": round(float(np.linalg.norm(offset, axis=1).max()), 4),
        "root_path_ratio": round(_path_length(anchored) / max(_path_length(qpos), 1e-9), 4),
    }
    return anchored, report
