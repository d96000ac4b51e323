"""Motion-imitation reward terms as pure functions over batched arrays, and the envs' fused
version of the same reward (:class:`ImitationReward`).

Each ``*_error`` function returns the squared error inside one exponential, per batch row; the
reward of term i is ``exp(−α_i · error_i)`` and the total is ``Σ w_i · exp(−α_i · error_i)`` with
(w, α) from :mod:`rfc_gym.config` (``WORLD_REWARD``: DeepMimic, world frame; ``LOCAL_REWARD``:
EgoPose, heading frame). Inputs carry a leading batch axis ``B``; quaternions are (w, x, y, z);
positions in metres (world unless stated), angles in radians.
"""

from __future__ import annotations

import math

import numpy as np

from rfc_gym.config import RewardSpec
from rfc_gym.envs.residual import rotate_scalar
from rfc_gym.math3d import heading_quat, quat_angle, quat_conj, quat_mul, quat_rotate, quat_rotate_inv


def local_rotations(body_quat: np.ndarray, parent: np.ndarray) -> np.ndarray:
    """Each body's rotation relative to its parent, (B, nb, 4); the root keeps its world rotation.

    :param parent: (nb,) index of each body's parent in the same array, −1 for the root.
    """
    par = body_quat[:, np.maximum(parent, 0)]
    local = quat_mul(quat_conj(par), body_quat)
    roots = parent < 0
    local[:, roots] = body_quat[:, roots]
    return local


def pose_error(sim_local: np.ndarray, ref_local: np.ndarray, joints: np.ndarray | slice) -> np.ndarray:
    """Σ_j θ_j² with θ_j the geodesic angle between simulated and reference local rotations (rad²).

    :param joints: body indices (an index array or a slice) of the bodies compared.
    """
    d = quat_mul(quat_conj(sim_local[:, joints]), ref_local[:, joints])
    theta = quat_angle(d)
    return np.add.reduce(theta * theta, axis=-1)


def squared_distance_sum(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Σ over all but the batch axis of (a − b)²."""
    d = (a - b).reshape(len(a), -1)
    return np.add.reduce(d * d, axis=-1)


def heading_frame_points(points: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    """World points (B, k, 3) → the heading frame centred at the root (B, k, 3)."""
    h = heading_quat(root_quat)[:, None, :]
    return quat_rotate_inv(np.broadcast_to(h, points.shape[:-1] + (4,)), points - root_pos[:, None, :])


def root_velocity_heading(qvel: np.ndarray, root_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Root linear (world → heading) and angular (root local → heading) velocity, (B, 3) each."""
    h = heading_quat(root_quat)
    lin = quat_rotate_inv(h, qvel[:, 0:3])
    ang_world = quat_rotate(root_quat, qvel[:, 3:6])
    return lin, quat_rotate_inv(h, ang_world)


def combine(spec: RewardSpec, errors: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Weighted sum of exponentials. Returns (reward (B,), {term: exp(−α e) (B,)})."""
    terms = {k: np.exp(-spec.alphas[k] * errors[k]) for k in spec.weights}
    return weighted_total(spec, terms), terms


def weighted_total(spec: RewardSpec, terms: dict[str, np.ndarray]) -> np.ndarray:
    """Σ_k w_k · term_k (B,), summed in ``spec.weights`` order."""
    total = None
    for k, w in spec.weights.items():
        total = w * terms[k] if total is None else total + w * terms[k]
    return total


def world_errors(sim: dict, ref: dict, parent: np.ndarray, joints: np.ndarray) -> dict[str, np.ndarray]:
    """DeepMimic errors. ``sim``/``ref`` hold ``body_quat`` (B, nb, 4), ``qvel`` (B, nv),
    ``ee_pos`` (B, ne, 3), ``com`` (B, 3), world frame.

    pose: joint local rotations (incl. the root's world orientation); vel: hinge velocities
    (qvel[6:], rad/s); ee: end-effector positions; com: centre of mass.
    """
    return {
        "pose": pose_error(local_rotations(sim["body_quat"], parent), local_rotations(ref["body_quat"], parent), joints),
        "vel": squared_distance_sum(sim["qvel"][:, 6:], ref["qvel"][:, 6:]),
        "ee": squared_distance_sum(sim["ee_pos"], ref["ee_pos"]),
        "com": squared_distance_sum(sim["com"], ref["com"]),
    }


def local_errors(sim: dict, ref: dict, parent: np.ndarray, joints: np.ndarray) -> dict[str, np.ndarray]:
    """EgoPose errors, heading frame. ``sim``/``ref`` additionally hold ``root_pos`` (B, 3),
    ``root_quat`` (B, 4).

    pose: joint local rotations (root excluded); ee: end effectors relative to the root in the
    heading frame; root_pose: (h − ĥ)² + θ(q_root, q̂_root)²; root_vel_lin / root_vel_ang: root
    linear (m/s) and angular (rad/s) velocity errors in the heading frame.
    """
    sim_local = local_rotations(sim["body_quat"], parent)
    ref_local = local_rotations(ref["body_quat"], parent)
    sim_ee = heading_frame_points(sim["ee_pos"], sim["root_pos"], sim["root_quat"])
    ref_ee = heading_frame_points(ref["ee_pos"], ref["root_pos"], ref["root_quat"])
    dq = quat_mul(quat_conj(sim["root_quat"]), ref["root_quat"])
    sv, sw = root_velocity_heading(sim["qvel"], sim["root_quat"])
    rv, rw = root_velocity_heading(ref["qvel"], ref["root_quat"])
    return {
        "pose": pose_error(sim_local, ref_local, joints[1:] if joints[0] == 0 else joints),
        "ee": squared_distance_sum(sim_ee, ref_ee),
        "root_pose": (sim["root_pos"][:, 2] - ref["root_pos"][:, 2]) ** 2 + quat_angle(dq) ** 2,
        "root_vel_lin": squared_distance_sum(sv, rv),
        "root_vel_ang": squared_distance_sum(sw, rw),
    }


def imitation_reward(kind: str, spec: RewardSpec, sim: dict, ref: dict, parent: np.ndarray):
    """r_im for ``kind`` in {"world", "local"}: (reward (B,), {term: value (B,)}), from the raw
    arrays of :func:`world_errors` / :func:`local_errors`.

    The local root-velocity term is EgoPose's exp(−(‖Δv‖² + α_rv‖Δω‖²)) with α_rv = 0.1: the
    linear part has unit sharpness, so ``spec.alphas["root_vel"]`` scales the angular part only.
    The local pose term leaves out the root (body 0), whose rotation is in root_pose. The readable
    formulas; the envs compute the same values with :class:`ImitationReward`.
    """
    joints = np.arange(len(parent))
    if kind == "world":
        return combine(spec, world_errors(sim, ref, parent, joints))
    if kind == "local":
        e = local_errors(sim, ref, parent, joints)
        terms = {
            "pose": np.exp(-spec.alphas["pose"] * e["pose"]),
            "ee": np.exp(-spec.alphas["ee"] * e["ee"]),
            "root_pose": np.exp(-spec.alphas["root_pose"] * e["root_pose"]),
            "root_vel": np.exp(-(e["root_vel_lin"] + spec.alphas["root_vel"] * e["root_vel_ang"])),
        }
        return weighted_total(spec, terms), terms
    raise ValueError(f"reward kind must be 'world' or 'local', got {kind!r}")


# ---------------------------------------------------------------------------------------------
# The envs' reward: the values of imitation_reward in ~25 NumPy calls for any batch size (the
# readable version above costs ~100, each ~0.5–2 µs on these small arrays).
#
# Hamilton product (a ⊗ b)_k = Σ_i a_i · S[i, k] · b[P[i, k]] (math3d.quat_mul's tables). With a
# = conj(c) the conjugate's signs fold into the table (_CSIGN): (conj(c) ⊗ b)_k = Σ_i c_i ·
# _CSIGN[i, k] · b[P[i, k]]: bitwise the same products (signs are exact) summed in the same order
# (i = 0…3), so the local rotations and their differences equal quat_mul's to the last bit. The
# reference side b[P] · _CSIGN is tabulated once per clip.
_PERM = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_CSIGN = np.array([[1.0, 1.0, 1.0, 1.0], [-1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-1.0, -1.0, 1.0, 1.0]]) \
    * np.array([1.0, -1.0, -1.0, -1.0])[:, None]
# MuJoCo's world body (id 0) has the identity orientation: as the root's "parent" it makes the
# root's local rotation identity ⊗ q = q, with no special case.
_WORLD_BODY = 0
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _conj_mul(c: np.ndarray, b_table: np.ndarray) -> np.ndarray:
    """conj(c) ⊗ b for c (…, 4) and b's table b[P] · _CSIGN (…, 4, 4)."""
    return np.add.reduce(c[..., :, None] * b_table, axis=-2)


def _local_rotations(xquat: np.ndarray, body: slice | np.ndarray, parent: np.ndarray) -> np.ndarray:
    """conj(parent) ⊗ body for world orientations ``xquat`` (B, nbody_model, 4) indexed by MuJoCo
    body id: each body's rotation relative to its parent (the root's: its world rotation)."""
    return _conj_mul(xquat[:, parent], xquat[:, body].take(_PERM, axis=-1) * _CSIGN)


def _local_vector_row(qpos7: list[float], qvel6: list[float], ee: list[list[float]], out: np.ndarray) -> None:
    """The local reward's per-row vector (3·ne + 7,): end effectors relative to the root in the
    heading frame (m), root linear velocity (m/s, world → heading), root angular velocity
    (rad/s, root local → world → heading), root height (m). ``qpos7`` = root position and
    quaternion, ``qvel6`` = root velocities, ``ee`` = world end-effector positions, as floats."""
    px, py, pz, w, x, y, z = qpos7
    yaw = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    c, s = math.cos(yaw), math.sin(yaw)
    vals: list[float] = []
    for ex, ey, ez in ee:
        dx, dy = ex - px, ey - py
        vals += (c * dx + s * dy, c * dy - s * dx, ez - pz)
    vx, vy, vz, ox, oy, oz = qvel6
    ax, ay, az = rotate_scalar(w, x, y, z, ox, oy, oz)
    vals += (c * vx + s * vy, c * vy - s * vx, vz, c * ax + s * ay, c * ay - s * ax, az, pz)
    out[:] = vals


class ImitationReward:
    """r_im of one reward kind against one reference motion, fused for speed.

    Per step, each simulated humanoid contributes its world body orientations ``xquat``
    (nbody_model, 4) (MuJoCo's, world body included) and a vector row written by
    :meth:`write_vector` (world: hinge velocities, end effectors, CoM; local: the heading-frame
    quantities of :func:`_local_vector_row`). :meth:`__call__` then compares B rows with the
    reference's tabulated frames: local rotations (conj(parent) ⊗ body) and their geodesic angles
    to the reference's, squared differences of the vectors, per-term sums in one ``reduceat``, the
    exponentials and the weighted sum: ~25 NumPy calls for any B. The values are those of
    :func:`imitation_reward` to ~1e-16 (same formulas, sums grouped differently; the local
    root_pose angle uses the root's normalised body orientation ``xquat``, equal to the qpos
    quaternion to rounding). Row results do not depend on B or on the other rows, so the single
    env (B = 1) and the vector env (B = N) agree bit for bit.

    :param body_ids: (nb,) MuJoCo ids of the reference's bodies, in ``reference.body_quat`` order.
    :param parent_ids: (nb,) MuJoCo ids of their parents (the root's: the world body, 0).
    :param ee_ids: (ne,) MuJoCo ids of the end effectors, in ``reference.ee_pos`` order.
    :param hinge_dofs: the hinge velocities in qvel (world reward).
    """

    def __init__(self, kind: str, spec: RewardSpec, reference, body_ids: np.ndarray, parent_ids: np.ndarray,
                 ee_ids: np.ndarray, hinge_dofs: slice):
        if kind not in ("world", "local"):
            raise ValueError(f"reward kind must be 'world' or 'local', got {kind!r}")
        body_ids = np.asarray(body_ids)
        self.kind, self.spec = kind, spec
        self.names = list(spec.weights)
        self._parent = np.asarray(parent_ids)
        self._body = slice(int(body_ids[0]), int(body_ids[0]) + len(body_ids)) \
            if np.array_equal(body_ids, np.arange(body_ids[0], body_ids[0] + len(body_ids))) else body_ids
        self._ee_ids = np.asarray(ee_ids)
        self._hinges = hinge_dofs
        self._root_body = int(body_ids[0])
        nb, ne = len(body_ids), len(self._ee_ids)
        T = reference.num_frames
        # Reference local rotations from its world orientations laid out by MuJoCo body id.
        ref_xquat = np.zeros((T, max(int(body_ids.max()), int(self._parent.max())) + 1, 4))
        ref_xquat[:, _WORLD_BODY] = _IDENTITY
        ref_xquat[:, body_ids] = reference.body_quat
        self._ref_table = _local_rotations(ref_xquat, body_ids, self._parent).take(_PERM, axis=-1) * _CSIGN
        if kind == "world":
            self._nh = nh = reference.qvel[:, hinge_dofs].shape[1]
            self._ref_vec = np.concatenate(
                [reference.qvel[:, hinge_dofs], reference.ee_pos.reshape(T, -1), reference.com], axis=1)
            # Squared terms: θ² (nb) | hinge vel (nh) | ee (3 ne) | com (3): pose, vel, ee, com.
            offsets, columns = [0, nb, nb + nh, nb + nh + 3 * ne], ["pose", "vel", "ee", "com"]
        else:
            self._ref_vec = np.empty((T, 3 * ne + 7))
            for t in range(T):
                _local_vector_row(reference.qpos[t, 0:7].tolist(), reference.qvel[t, 0:6].tolist(),
                                  reference.ee_pos[t].tolist(), self._ref_vec[t])
            # Squared terms: θ_root² | θ² of bodies 1… | ee (3 ne) | root lin vel (3) | root ang vel (3) | Δz²
            offsets = [0, 1, nb, nb + 3 * ne, nb + 3 * ne + 3, nb + 3 * ne + 6]
            columns = ["pose", "ee", "root_pose", "root_vel"]
        self._nb = nb
        self._offsets = np.array(offsets)
        self._nsq = nb + self._ref_vec.shape[1]
        missing = [k for k in self.names if k not in columns]
        if missing or len(self.names) != len(columns):
            raise ValueError(f"reward spec terms {self.names} do not match the {kind} reward's terms {columns}")
        order = [columns.index(k) for k in self.names]
        self._order = None if order == list(range(len(columns))) else np.array(order)
        alphas = {**spec.alphas, "root_vel": 1.0} if kind == "local" else spec.alphas  # local root_vel: α inside
        self._neg_alpha = -np.array([alphas[k] for k in self.names])
        self._weights = np.array([spec.weights[k] for k in self.names])
        self._alpha_rv = spec.alphas.get("root_vel", 0.0)
        self.vector_size = self._ref_vec.shape[1]

    def write_vector(self, qpos: np.ndarray, qvel: np.ndarray, xpos: np.ndarray, subtree_com: np.ndarray,
                     out: np.ndarray) -> None:
        """One humanoid's vector row (``vector_size``,) into ``out`` from its MjData arrays (after
        kinematics and CoM are current)."""
        if self.kind == "world":
            nh = self._nh
            out[:nh] = qvel[self._hinges]
            np.take(xpos, self._ee_ids, axis=0, out=out[nh:-3].reshape(-1, 3))
            out[-3:] = subtree_com[self._root_body]
        else:
            _local_vector_row(qpos[0:7].tolist(), qvel[0:6].tolist(), xpos[self._ee_ids].tolist(), out)

    def __call__(self, xquat: np.ndarray, vec: np.ndarray, index: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(reward (B,), terms (B, len(names))) for xquat (B, nbody_model, 4) and vector rows
        (B, vector_size) against reference frame(s) ``index`` (an int or (B,) ints)."""
        b, nb = xquat.shape[0], self._nb
        # d = conj(s) ⊗ r per body (s, r: simulated and reference local rotations) and its
        # geodesic angle θ = 2 atan2(|vec d|, |d_w|) (math3d.quat_angle), θ² into the sums.
        d = _conj_mul(_local_rotations(xquat, self._body, self._parent), self._ref_table[index])
        dd = d * d
        theta = np.arctan2(np.sqrt(dd[..., 1] + dd[..., 2] + dd[..., 3]), np.abs(d[..., 0]))
        theta *= 2.0
        sq = np.empty((b, self._nsq))
        np.multiply(theta, theta, out=sq[:, :nb])
        dv = sq[:, nb:]
        np.subtract(vec, self._ref_vec[index], out=dv)
        np.multiply(dv, dv, out=dv)
        sums = np.add.reduceat(sq, self._offsets, axis=1)
        if self.kind == "world":
            errors = sums  # pose, vel, ee, com
        else:
            errors = np.empty((b, 4))
            errors[:, 0:2] = sums[:, 1:3]  # pose (bodies 1…), ee
            np.add(sums[:, 5], sums[:, 0], out=errors[:, 2])  # root_pose: Δz² + θ_root²
            np.add(sums[:, 3], self._alpha_rv * sums[:, 4], out=errors[:, 3])  # root_vel: ‖Δv‖² + α‖Δω‖²
        if self._order is not None:
            errors = errors[:, self._order]
        terms = np.exp(errors * self._neg_alpha)
        return np.add.reduce(terms * self._weights, axis=1), terms
