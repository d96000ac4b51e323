"""Retargeting the captured joint angles to the humanoid: soles flat on the floor, balance.

The clips' performers (subjects 05, 88, 90) are not skeleton 08: their joint angles on this body
tilt the soles (the cartwheel's first frame stands 15–19° toes-up on the sole corners), leave one
foot centimetres above the floor while the other stands, and put the centre of mass off the feet
where the performer stood still. Nothing can hold such a frame from rest. After the vertical
placement (:mod:`rfc_gym.mocap.supports`), per frame, with MuJoCo's own Jacobians:

1. **Flat-foot supports** are the support frames of a foot whose captured sole is within
   :data:`FLAT_TILT` of level, or :data:`STILL_FLAT_TILT` where the performer stands still
   (beyond it the performer is rising on the toes or pushing off, and the sole stays as
   captured). Their weight fades in and out over :data:`FADE` frames inside each run.
2. **Reach.** The root height is changed so that the *highest* flat foot's level sole is on the
   floor (its ankle at the sole depth): every other flat foot is then at or below its goal, so its
   leg only has to bend to reach it, never to stretch beyond straight (smoothed over time); but
   no lower than keeps the hands and the rest of the upper body out of the floor.
3. **Leg IK** (Levenberg–Marquardt on the hip, knee and ankle hinges of that leg; the root and
   everything else as captured): the foot's orientation level with its heading kept, the ankle
   at the sole depth above the floor and where it was horizontally; knees may not hyperextend
   past straight, and a nearly straight knee is also tried bent (:data:`KNEE_RESTART`). A foot
   that is not a flat support but near the floor (pivoting, on its toes) is held where the placed
   clip had it, its leg bending by what the pelvis was lowered.
4. **Balance** where the performer stood still (whole-body COM speed under
   :data:`~rfc_gym.mocap.supports.STILL_SPEED`, faded over :data:`STILL_FADE` frames): the pelvis
   moves horizontally until the COM is within :data:`BALANCE_RADIUS` of the line between the flat
   soles' centres, the legs re-solved (and the pelvis lowered where a foot is then out of reach).
5. The joint-space corrections are smoothed over time (Gaussian, :data:`CORRECTION_SIGMA`
   frames), so tasks switching on and off never make the reference jump (its finite-difference
   velocity is the env's target); what then still penetrates the floor is lifted locally.

World frame, Z-up, metres, radians; quaternions (w, x, y, z).
"""

from __future__ import annotations

import mujoco
import numpy as np

from rfc_gym.mocap.supports import (
    FEET,
    SupportGeoms,
    STILL_SPEED,
    clean_runs,
    detect_supports,
    gaussian_smooth,
    lift_out_of_floor,
)

#: A support foot is flattened only where its captured sole is within this tilt of level (deg).
FLAT_TILT = 30.0
#: ... or within this tilt where the performer stands still (a standing foot tilted further is a
#: capture or skeleton mismatch, not a push-off).
STILL_FLAT_TILT = 60.0
#: Frames over which a flat-foot support's weight fades in and out inside its run.
FADE = 3
#: Frames over which the balance task fades out around still frames.
STILL_FADE = 8
#: A foot that is not a flat support but whose sole is lower than KEEP_HEIGHT (m) is held where
#: it was while the pelvis is lowered (fully below KEEP_HEIGHT − KEEP_FADE).
KEEP_HEIGHT = 0.06
KEEP_FADE = 0.03
#: Smoothing (Gaussian sigma, frames) of the root-height change that makes flat feet reachable.
REACH_SIGMA = 2.0
#: Smoothing (Gaussian sigma, frames) of the joint-space corrections over time.
CORRECTION_SIGMA = 1.5
#: Where the performer stood still, the COM is brought within this distance (m, horizontal) of
#: the line between the supporting soles' centres: inside the support polygon of two 25 × 9 cm
#: soles with a margin.
BALANCE_RADIUS = 0.03
#: Pelvis shifts per still frame (each followed by the legs' re-solve).
BALANCE_ITERATIONS = 4

_W_POS = 100.0  # ankle position residual (m) weight: 1 cm costs as much as 1 rad of posture
_W_ROT = 20.0  # foot orientation residual (rad) weight
_W_POSTURE = 1.0
_DAMPING = 1e-3
_ITERATIONS = 40
_MAX_STEP = 0.1  # largest hinge change per iteration, rad
#: Second start of the leg IK with the knee bent this much more (rad), for nearly straight knees.
KNEE_RESTART = 0.5


def _fade(flags: np.ndarray, fade: int) -> np.ndarray:
    """Weights: 1 on the flagged frames, falling linearly to 0 over ``fade`` frames outside."""
    if not flags.any():
        return flags.astype(float)
    idx = np.flatnonzero(flags)
    t = np.arange(len(flags))
    dist = np.abs(t[:, None] - idx[None, :]).min(axis=1)
    return np.clip(1.0 - dist / (fade + 1.0), 0.0, 1.0)


def _fade_inside(flags: np.ndarray, fade: int = FADE) -> np.ndarray:
    """Weights fading in and out linearly over ``fade`` frames *inside* each run (a flattened
    sole is released before the captured foot rolls onto its toes). A run touching the clip's
    first or last frame is at full weight there."""
    if not flags.any():
        return flags.astype(float)
    outside = np.flatnonzero(~flags)
    if not len(outside):
        return np.ones(len(flags))
    t = np.arange(len(flags))
    dist = np.abs(t[:, None] - outside[None, :]).min(axis=1)
    return np.clip(dist / fade, 0.0, 1.0) * flags


def _level(xmat: np.ndarray) -> np.ndarray:
    """The level orientation (w, x, y, z) with the heading of a body's x axis."""
    yaw = np.arctan2(xmat[3], xmat[0])
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _slerp(a: np.ndarray, b: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation from unit quaternion ``a`` (u = 0) to ``b`` (u = 1), both (w, x, y, z)."""
    if np.dot(a, b) < 0:
        b = -b
    ang = np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))
    if ang < 1e-9:
        return a.copy()
    return (np.sin((1 - u) * ang) * a + np.sin(u * ang) * b) / np.sin(ang)


def _rot_error(target: np.ndarray, xquat: np.ndarray) -> np.ndarray:
    """World-frame rotation vector taking orientation ``xquat`` to ``target``."""
    err = np.empty(3)
    mujoco.mju_subQuat(err, target, xquat)  # in xquat's frame: xquat ⊗ exp(err) = target
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, xquat)
    return mat.reshape(3, 3) @ err


class _Legs:
    """Per-foot leg chains and the IK that moves them."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)
        self.body = {f: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f) for f in FEET}
        self.dofs = {f: self._chain_dofs(f) for f in FEET}
        # Hinge limits (qpos index 7 + i ↔ joint 1 + i); knees may not straighten past 0 here.
        self.lo = model.jnt_range[1:, 0].copy()
        self.hi = model.jnt_range[1:, 1].copy()
        self.limited = model.jnt_limited[1:].astype(bool)
        # The knee (shank) body is the foot's parent; knee hinges in hinge order, and their qpos.
        knee_body = {f: int(model.body_parentid[self.body[f]]) for f in FEET}
        self.knee = np.isin(model.jnt_bodyid[1:], list(knee_body.values()))
        self.knee_qpos = {f: int(model.jnt_qposadr[1 + np.flatnonzero(model.jnt_bodyid[1:] == b)[0]]) for f, b in knee_body.items()}
        self.jacp = np.zeros((3, model.nv))
        self.jacr = np.zeros((3, model.nv))

    def _chain_dofs(self, foot: str) -> np.ndarray:
        m = self.model
        chain, b = set(), self.body[foot]
        while b > 1:  # up to, not including, the root
            chain.add(b)
            b = int(m.body_parentid[b])
        return np.array(sorted(int(m.jnt_dofadr[j]) for j in range(1, m.njnt) if int(m.jnt_bodyid[j]) in chain))

    def clip(self, q: np.ndarray, captured: np.ndarray) -> None:
        """Hinge ranges; knees no further extended than straight or than captured."""
        h = q[7:]
        lo = np.where(self.knee, np.maximum(self.lo, np.minimum(0.0, captured[7:])), self.lo)
        q[7:] = np.where(self.limited, np.clip(h, lo, self.hi), h)

    def _residual(self, q: np.ndarray, posture: np.ndarray, foot: str, ankle: np.ndarray, quat: np.ndarray):
        """Weighted task residual e, its Jacobian J (leg dofs), the posture offset and the
        ankle position error (m) at ``q``."""
        m, d = self.model, self.data
        dofs, b = self.dofs[foot], self.body[foot]
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)  # the Jacobians are built from cdof, which mj_comPos computes
        mujoco.mj_jacBody(m, d, self.jacp, self.jacr, b)
        pos_err = ankle - d.xpos[b]
        J = np.vstack([_W_POS * self.jacp[:, dofs], _W_ROT * self.jacr[:, dofs]])
        e = np.concatenate([_W_POS * pos_err, _W_ROT * _rot_error(quat, d.xquat[b])])
        post = np.zeros(m.nv)
        mujoco.mj_differentiatePos(m, post, 1.0, q, posture)
        return e, J, post[dofs], float(np.linalg.norm(pos_err))

    def solve(self, q: np.ndarray, posture: np.ndarray, foot: str, ankle: np.ndarray, quat: np.ndarray) -> float:
        """Move ``foot``'s leg so its ankle is at ``ankle`` and it is oriented ``quat``, close to
        ``posture``; modifies ``q``; returns the remaining ankle position error (m).

        A nearly straight knee is a local minimum for raising the foot (the knee may not
        hyperextend, and its first-order effect on the ankle height is nil), so the solve is also
        started with that knee bent by :data:`KNEE_RESTART` and the better solution kept.
        """
        best_q, best = None, None
        for bend in (0.0, KNEE_RESTART):
            trial = q.copy()
            if bend:
                knee = self.knee_qpos[foot]
                if trial[knee] > KNEE_RESTART:
                    continue
                trial[knee] += bend
            err, cost = self._solve_from(trial, posture, foot, ankle, quat)
            if best is None or cost < best[1]:
                best_q, best = trial, (err, cost)
        q[:] = best_q
        return best[0]

    def _solve_from(self, q, posture, foot, ankle, quat) -> tuple[float, float]:
        """Levenberg–Marquardt from ``q`` (a step that does not lower the cost is rejected and the
        damping raised); modifies ``q``; returns (ankle error m, final cost)."""
        m = self.model
        dofs = self.dofs[foot]
        e, J, post, err = self._residual(q, posture, foot, ankle, quat)
        cost = float(e @ e + _W_POSTURE**2 * post @ post)
        lam = _DAMPING
        for _ in range(_ITERATIONS):
            H = J.T @ J + (_W_POSTURE**2 + lam) * np.eye(len(dofs))
            dq = np.linalg.solve(H, J.T @ e + _W_POSTURE**2 * post)
            step = float(np.abs(dq).max())
            if step > _MAX_STEP:
                dq *= _MAX_STEP / step
            full = np.zeros(m.nv)
            full[dofs] = dq
            trial = q.copy()
            mujoco.mj_integratePos(m, trial, full, 1.0)
            self.clip(trial, posture)
            e2, J2, post2, err2 = self._residual(trial, posture, foot, ankle, quat)
            cost2 = float(e2 @ e2 + _W_POSTURE**2 * post2 @ post2)
            if cost2 < cost:
                q[:] = trial
                e, J, post, err, cost = e2, J2, post2, err2, cost2
                lam = max(lam / 3.0, _DAMPING)
                if step < 1e-6:
                    break
            else:
                lam *= 10.0
                if lam > 1e8:
                    break
        return err, cost


def retarget(
    model: mujoco.MjModel, qpos: np.ndarray, fps: float, sole_depth: float
) -> tuple[np.ndarray, dict, dict[str, np.ndarray]]:
    """Retarget a vertically placed pose sequence (T, nq) onto the humanoid ``model`` (see the
    module docstring).

    :param sole_depth: how far the sole's bottom is below the ankle when level (m,
        :attr:`rfc_gym.config.FootSpec.depth`).
    :returns: the retargeted qpos, a report of what changed, and the flat-foot support flags
        ``{foot: (T,) bool}`` (for :func:`rfc_gym.mocap.supports.check_supports`).
    """
    placed = np.array(qpos, dtype=np.float64)
    T, nv = len(placed), model.nv
    sup = detect_supports(model, placed, fps)
    still_now = sup["com_speed"] < STILL_SPEED
    flat_flags = {
        f: clean_runs(sup["flags"][f] & ((sup["tilt"][f] < FLAT_TILT) | (still_now & (sup["tilt"][f] < STILL_FLAT_TILT))))
        for f in FEET
    }
    flat = {f: _fade_inside(flat_flags[f]) for f in FEET}
    any_flat = np.any([flat_flags[f] for f in FEET], axis=0)
    still = _fade((sup["com_speed"] < STILL_SPEED) & any_flat, STILL_FADE)
    legs = _Legs(model)
    geoms = SupportGeoms(model)
    d = legs.data
    leg_bodies = {int(model.dof_bodyid[i]) for f in FEET for i in legs.dofs[f]}
    leg_geoms = {int(g) for g in geoms.body_geoms if int(model.geom_bodyid[g]) in leg_bodies}

    # 2. Reach: the highest flat foot's level sole on the floor (weighted; smoothed), but never
    # lower than keeps the hands (and the rest of the upper body) out of the floor. A foot that
    # is not a flat support (pivoting, on its toes) is kept where it was by its own leg below.
    reach = np.zeros(T)
    for t in range(T):
        feet = [f for f in FEET if flat[f][t] > 0]
        if feet:
            d.qpos[:] = placed[t]
            mujoco.mj_kinematics(model, d)
            reach[t] = min(flat[f][t] * (sole_depth - d.xpos[legs.body[f], 2]) for f in feet)
            others = [geoms.lowest(d, g)[2] for g in geoms.body_geoms if g not in leg_geoms]
            reach[t] = max(reach[t], -max(0.0, min(others)))
    reach = gaussian_smooth(reach, REACH_SIGMA)
    base = placed.copy()
    base[:, 2] += reach

    # 3–4. Leg IK and balance, frame by frame.
    out = base.copy()
    ankle_err = np.zeros(T)
    for t in range(T):
        feet = [f for f in FEET if flat[f][t] > 0]
        if not feet:
            continue
        q = base[t].copy()
        # Where each foot is kept if it is not (yet) a flat support: where the placed clip had it
        # while it is near the floor (weight 1 at the floor, 0 above KEEP_HEIGHT + KEEP_FADE; its
        # leg bends by what the pelvis was lowered), lowered with the pelvis above that, and never
        # into the floor (the orientation is kept, so the sole moves with the ankle): a sole left
        # in the floor would lift the whole frame, and the standing foot with it.
        d.qpos[:] = placed[t]
        mujoco.mj_kinematics(model, d)
        goals = {}
        for f in FEET:
            b = legs.body[f]
            low = geoms.lowest(d, geoms.sole[f][0])[2]
            keep = float(np.clip((KEEP_HEIGHT - low) / KEEP_FADE, 0.0, 1.0))
            ankle = d.xpos[b].copy()
            ankle[2] += (1.0 - keep) * reach[t]
            ankle[2] += max(0.0, -(low + (1.0 - keep) * reach[t]))
            w = flat[f][t]
            if w > 0:
                # A flat support: the sole level on the floor, faded in from the kept pose.
                ankle[2] = (1.0 - w) * ankle[2] + w * sole_depth
                goals[f] = (ankle, _slerp(d.xquat[b].copy(), _level(d.xmat[b]), w))
            elif keep > 0:
                goals[f] = (ankle, d.xquat[b].copy())
        feet_solved = list(goals)
        rounds = BALANCE_ITERATIONS if still[t] > 0 else 2
        for _ in range(rounds):
            if still[t] > 0:
                d.qpos[:] = q
                mujoco.mj_kinematics(model, d)
                mujoco.mj_comPos(model, d)
                com = d.subtree_com[1, :2]
                target = _support_target(com, [d.geom_xpos[geoms.sole[f][0], :2] for f in feet])
                q[0:2] += still[t] * (target - com)
            ankle_err[t] = max(legs.solve(q, base[t], f, *goals[f]) for f in feet_solved)
            # A goal out of the leg's reach (a straight knee; the pelvis moved over the feet):
            # lower the pelvis by what the highest ankle still lacks and solve again.
            d.qpos[:] = q
            mujoco.mj_kinematics(model, d)
            lack = max(d.xpos[legs.body[f], 2] - goals[f][0][2] for f in feet)
            if lack > 1e-3:
                q[2] -= lack
                ankle_err[t] = max(legs.solve(q, base[t], f, *goals[f]) for f in feet_solved)
        out[t] = q

    # 5. Smooth the corrections over time, then lift what still penetrates.
    delta = np.zeros((T, nv))
    for t in range(T):
        mujoco.mj_differentiatePos(model, delta[t], 1.0, placed[t], out[t])
    delta = gaussian_smooth(delta, CORRECTION_SIGMA)
    final = placed.copy()
    for t in range(T):
        mujoco.mj_integratePos(model, final[t], delta[t], 1.0)
        legs.clip(final[t], placed[t])
    final, lift = lift_out_of_floor(model, final)
    report = {
        "flat_support_frames": {f: int(flat_flags[f].sum()) for f in FEET},
        "balanced_frames": int((still > 0).sum()),
        "reach_range_m": [round(float(reach.min()), 4), round(float(reach.max()), 4)],
        "max_joint_change_deg": round(float(np.degrees(np.abs(delta[:, 6:]).max(initial=0.0))), 1),
        "ik_ankle_error_max_m": round(float(ankle_err.max(initial=0.0)), 4),
        "retarget_lifted_frames": lift["lifted_frames"],
        "retarget_max_lift_m": lift["max_lift_m"],
    }
    return final, report, flat_flags


def _support_target(com: np.ndarray, soles: list[np.ndarray]) -> np.ndarray:
    """Where the COM (horizontal, (2,)) should be to stand: unchanged if it is within
    :data:`BALANCE_RADIUS` of the support line (the segment between the sole centres; their
    centre for one foot), else the nearest point at that distance from it."""
    a = soles[0]
    b = soles[-1]
    ab = b - a
    u = 0.0 if float(ab @ ab) < 1e-12 else float(np.clip((com - a) @ ab / (ab @ ab), 0.0, 1.0))
    nearest = a + u * ab
    off = com - nearest
    dist = float(np.linalg.norm(off))
    if dist <= BALANCE_RADIUS:
        return com.copy()
    return nearest + off * (BALANCE_RADIUS / dist)
