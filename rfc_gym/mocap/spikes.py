"""One-frame glitches ("spikes") in raw AMC angles: detection and repair at the capture rate.

Marker-based capture sometimes swaps or loses markers for a few frames; the solved joint angles
then jump away and back within a fraction of a second (raw 90_02, AMC frames 396–403: the left
femur's rx goes −38° → −133° → −49° and the left foot follows, hinge speeds of ~60 rad/s at
30 Hz). No body can follow that, and a random-start episode that begins on it starts at those
velocities. A spike is told apart from fast genuine motion by its shape: the angles leave their
course at a speed no joint of these clips reaches otherwise *and come back* to where they were
within :data:`MAX_SPIKE_SECONDS`. Speeds and distances are geodesic angles between the bone's
rotations (Euler-angle rates blow up near gimbal lock and would flag genuine spins). The frames in
between are replaced by linear interpolation of the (unwrapped) raw values, per bone.
"""

from __future__ import annotations

import numpy as np

#: Angular speed of a bone relative to its parent (rad/s, geodesic, at the capture rate) above
#: which a jump may be a spike.
JUMP_SPEED = 30.0
#: Longest run of glitched frames that is repaired, seconds.
MAX_SPIKE_SECONDS = 0.12
#: After the run the angles must be back within this fraction of the excursion (max deviation
#: inside the run from the last good frame) of where they left.
RETURN_FRACTION = 0.35


def _rotations(values: np.ndarray, dofs: tuple[str, ...]) -> np.ndarray:
    """(T, 3, 3) rotations Rz·Ry·Rx of a bone's raw angles (degrees; absent dofs are 0)."""
    T = len(values)
    ang = {d: np.zeros(T) for d in ("rx", "ry", "rz")}
    for k, d in enumerate(dofs):
        if d in ang:
            ang[d] = np.radians(values[:, k])
    out = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    for d, (i, j) in (("rx", (1, 2)), ("ry", (2, 0)), ("rz", (0, 1))):
        c, s = np.cos(ang[d]), np.sin(ang[d])
        r = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        r[:, i, i], r[:, j, j], r[:, i, j], r[:, j, i] = c, c, -s, s
        out = r @ out
    return out


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rotations a and b (broadcast over leading axes)."""
    tr = np.einsum("...ij,...ij->...", a, b)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def find_spikes(values: np.ndarray, fps: float, dofs: tuple[str, ...] = ("rx", "ry", "rz")) -> list[tuple[int, int]]:
    """Glitched frame runs ``(first, last)`` (inclusive) of one bone's raw values.

    :param values: (T, k) raw angles of one bone in degrees (CMU's ``:DEGREES``), capture rate.
    :param fps: the capture rate, Hz.
    :param dofs: the bone's dof names, one per column (``"rx"``, ``"ry"``, ``"rz"``).
    """
    if len(values) < 3 or values.shape[1] == 0:
        return []
    v = _rotations(values, dofs)
    speed = _angle(v[:-1], v[1:]) * fps  # speed[t]: frame t → t+1
    max_len = max(1, int(round(MAX_SPIKE_SECONDS * fps)))
    runs: list[tuple[int, int]] = []
    t = 0
    while t < len(speed):
        if speed[t] <= JUMP_SPEED:
            t += 1
            continue
        base = v[t]  # last good frame
        found = None
        for end in range(t + 1, min(t + max_len, len(v) - 2) + 1):
            # Frames t+1 … end glitched, end+1 good again?
            excursion = _angle(v[t + 1 : end + 1], base).max()
            back = _angle(v[end + 1], base)
            if excursion > 0 and back <= RETURN_FRACTION * excursion and speed[end] > 0.5 * JUMP_SPEED:
                found = end
                break
        if found is None:
            t += 1
            continue
        runs.append((t + 1, found))
        t = found + 1
    return runs


def repair_spikes(
    values: dict[str, np.ndarray], fps: float, dofs: dict[str, tuple[str, ...]], bones
) -> tuple[dict[str, np.ndarray], dict]:
    """Replace glitched frames of every bone by linear interpolation of its unwrapped raw values.

    :param values: bone → (T, k) raw AMC values (degrees for rotations); the root is skipped
        (its translation is in length units and its rotation is repaired with the whole body).
    :param dofs: bone → its dof names (the ASF's), one per column of ``values[bone]``.
    :param bones: the bones to repair: those the humanoid actuates (welded bones such as toes and
        hands glitch often, but their angles are never used).
    :returns: the repaired values (new arrays for repaired bones) and a report
        ``{"spikes": [{"bone", "first", "last"}...] (AMC frame indices), "frames": n}``.
    """
    out = dict(values)
    found = []
    for bone, vals in values.items():
        if bone == "root" or bone not in bones or vals.ndim != 2 or vals.shape[1] == 0:
            continue
        runs = find_spikes(vals, fps, dofs[bone])
        if not runs:
            continue
        fixed = np.degrees(np.unwrap(np.radians(vals), axis=0))
        for first, last in runs:
            a, b = first - 1, last + 1
            w = (np.arange(first, last + 1) - a) / (b - a)
            fixed[first : last + 1] = fixed[a] + w[:, None] * (fixed[b] - fixed[a])
            found.append({"bone": bone, "first": int(first), "last": int(last)})
        out[bone] = fixed
    return out, {"spikes": found, "frames": int(sum(r["last"] - r["first"] + 1 for r in found))}
