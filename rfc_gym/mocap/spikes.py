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

A *flip* is the other failure of the solve: a bone's rotation jumps by a large angle within one
capture frame and stays there (raw 88_01, AMC frame 75: the left foot turns 176° about its own
axis, from (rx, rz) = (−5°, 2°) to (−168°, 172°), and keeps that until the clip ends, so the
backflip lands on a foot turned backwards, its hinges clipped at their limits). No joint turns
:data:`FLIP_ANGLE` in one capture frame (≥ 72 rad/s at 60 fps), so such a jump is undone: from
the jump on, the raw angles get the offset of 0 or ±180° per Euler angle that makes the bone's
rotation continuous across it (motion within the flipped run is kept) — but only where the flip
lasts to the clip's end: a solve that jumps to the other branch and back is ambiguous (which side
is the glitch?) and is left alone.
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


#: Rotation within one capture frame (rad, geodesic) that no joint of these clips makes: a flip.
FLIP_ANGLE = 1.2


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


def find_flips(values: np.ndarray, dofs: tuple[str, ...] = ("rx", "ry", "rz")) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Undo the flips of one bone's raw values (degrees, capture rate; see the module docstring).

    At every jump of more than :data:`FLIP_ANGLE` (geodesic, between consecutive frames after
    correction) the offsets of ±180° or 0 per dof are tried on the raw values from that frame on,
    and the one that makes the rotation continuous across the jump is kept until the next jump
    (where offset 0 ends the flip). A jump no offset brings under ``FLIP_ANGLE`` is left.

    Only a flip that lasts to the clip's end is undone: if the raw angles come back, or jumps over
    :data:`FLIP_ANGLE` remain after the correction, the bone is left as it was.

    :returns: the corrected values (a copy) and the flipped runs ``(first, last)`` (inclusive).
    """
    values = np.asarray(values, dtype=np.float64)
    out = values.copy()
    if len(values) < 2 or values.shape[1] == 0:
        return out, []
    rot = _rotations(values, dofs)
    if not (_angle(rot[:-1], rot[1:]) > FLIP_ANGLE).any():
        return out, []
    offsets = np.array(np.meshgrid(*[[0.0, 180.0, -180.0]] * values.shape[1], indexing="ij")).reshape(values.shape[1], -1).T
    runs: list[tuple[int, int]] = []
    offset = np.zeros(values.shape[1])
    first = None
    prev = rot[0]
    for t in range(1, len(values)):
        now = _rotations((values[t] + offset)[None], dofs)[0]
        if _angle(now, prev) > FLIP_ANGLE:
            cand = _rotations(values[t] + offsets, dofs)  # every offset, (n, 3, 3)
            err = _angle(cand, prev[None])
            k = int(np.argmin(err + 1e-9 * np.abs(offsets).sum(axis=1)))  # ties: the smallest offset
            if err[k] < FLIP_ANGLE:
                if offsets[k].any() and first is None:
                    first = t  # a flip starts
                elif not offsets[k].any() and first is not None:
                    runs.append((first, t - 1))  # the raw angles are back
                    first = None
                offset = offsets[k]
                now = cand[k]
        # A flipped frame's angles back in (−180°, 180°]: the angle repair picks its own 2π equivalents.
        out[t] = values[t] if not offset.any() else 180.0 - (180.0 - values[t] - offset) % 360.0
        prev = now
    if first is not None:
        runs.append((first, len(values) - 1))
    fixed = _rotations(out, dofs)
    if (_angle(fixed[:-1], fixed[1:]) > FLIP_ANGLE).any() or any(last < len(values) - 1 for _, last in runs):
        # Jumps remain that no offset explains, or the raw angles come back: the solve alternates
        # between two branches (05_06's right femur, a leg raised high, jumps ~180° nine times and
        # spends 2 s on the other branch; with that run turned back, ballet1's longest flight
        # falls at 7.0 instead of 10.2 m/s², so the raw branch was the right one). Which side is
        # the glitch is then not clear: leave the bone. A flip that stays to the end is undone.
        return values.copy(), []
    return out, runs


def repair_flips(values: dict[str, np.ndarray], dofs: dict[str, tuple[str, ...]], bones) -> tuple[dict[str, np.ndarray], dict]:
    """:func:`find_flips` on every bone in ``bones`` (not the root; see :func:`repair_spikes`).

    :returns: the repaired values and ``{"flips": [{"bone", "first", "last"}...] (AMC frames), "frames": n}``.
    """
    out = dict(values)
    found = []
    for bone, vals in values.items():
        if bone == "root" or bone not in bones or vals.ndim != 2 or vals.shape[1] == 0:
            continue
        fixed, runs = find_flips(vals, dofs[bone])
        if runs:
            out[bone] = fixed
            found += [{"bone": bone, "first": int(a), "last": int(b)} for a, b in runs]
    return out, {"flips": found, "frames": int(sum(r["last"] - r["first"] + 1 for r in found))}
