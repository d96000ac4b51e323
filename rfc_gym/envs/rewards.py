"""Motion-imitation reward terms as pure functions over batched arrays.

Each ``*_error`` function returns the squared error inside one exponential, per batch row; the
reward of term i is ``exp(−α_i · error_i)`` and the total is ``Σ w_i · exp(−α_i · error_i)`` with
(w, α) from :mod:`rfc_gym.config` (``WORLD_REWARD``: DeepMimic, world frame; ``LOCAL_REWARD``:
EgoPose, heading frame). Inputs carry a leading batch axis ``B``; quaternions are (w, x, y, z);
positions in metres (world unless stated), angles in radians.
"""

from __future__ import annotations

import numpy as np

from rfc_gym.config import RewardSpec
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


def reward_features(kind: str, feats: dict, parent: np.ndarray) -> dict[str, np.ndarray]:
    """The per-row quantities the errors of ``kind`` compare, each (B, …), from one side only.

    Because they depend on one side only, the reference's are computed once per clip (all T
    frames) and indexed per step; :func:`reward_from_features` then compares them with the
    simulation's. ``feats`` holds the same arrays as :func:`world_errors` / :func:`local_errors`
    take. World: ``local_rot`` (B, nb, 4), ``hinge_vel`` (B, J) rad/s, ``ee_pos`` (B, ne, 3) m and
    ``com`` (B, 3) m, world frame. Local: ``local_rot``, ``ee_heading`` (B, ne, 3) m (heading frame
    at the root), ``root_z`` (B,) m, ``root_quat`` (B, 4), ``root_lin`` / ``root_ang`` (B, 3) m/s,
    rad/s (heading frame). Same values as the helpers above (heading_frame_points,
    root_velocity_heading), with the heading rotation done once for all of them (speed).
    """
    local = local_rotations(feats["body_quat"], parent)
    if kind == "world":
        return {"local_rot": local, "hinge_vel": feats["qvel"][:, 6:], "ee_pos": feats["ee_pos"], "com": feats["com"]}
    if kind == "local":
        ee, qvel, root_pos, root_quat = feats["ee_pos"], feats["qvel"], feats["root_pos"], feats["root_quat"]
        b, k = ee.shape[0], ee.shape[1]
        # Rows 0…k−1: end effectors relative to the root (world); k: root linear velocity (world);
        # k+1: root angular velocity (root local → world). All rotated into the heading frame at once.
        pts = np.empty((b, k + 2, 3))
        pts[:, :k] = ee - root_pos[:, None, :]
        pts[:, k] = qvel[:, 0:3]
        pts[:, k + 1] = quat_rotate(root_quat, qvel[:, 3:6])
        rot = quat_rotate_inv(heading_quat(root_quat)[:, None, :], pts)
        return {
            "local_rot": local,
            "ee_heading": rot[:, :k],
            "root_z": root_pos[:, 2],
            "root_quat": root_quat,
            "root_lin": rot[:, k],
            "root_ang": rot[:, k + 1],
        }
    raise ValueError(f"reward kind must be 'world' or 'local', got {kind!r}")


def reward_from_features(kind: str, spec: RewardSpec, sim: dict, ref: dict):
    """r_im from :func:`reward_features` of the simulation and the reference (same B rows):
    (reward (B,), {term: value (B,)}). Identical to :func:`imitation_reward` on the raw arrays."""
    if kind == "world":
        return combine(spec, {
            "pose": pose_error(sim["local_rot"], ref["local_rot"], slice(None)),
            "vel": squared_distance_sum(sim["hinge_vel"], ref["hinge_vel"]),
            "ee": squared_distance_sum(sim["ee_pos"], ref["ee_pos"]),
            "com": squared_distance_sum(sim["com"], ref["com"]),
        })
    if kind == "local":
        dq = quat_mul(quat_conj(sim["root_quat"]), ref["root_quat"])
        e_root_pose = (sim["root_z"] - ref["root_z"]) ** 2 + quat_angle(dq) ** 2
        e_lin = squared_distance_sum(sim["root_lin"], ref["root_lin"])
        e_ang = squared_distance_sum(sim["root_ang"], ref["root_ang"])
        terms = {
            # The root's world rotation is compared in root_pose, not in pose (bodies 1… only).
            "pose": np.exp(-spec.alphas["pose"] * pose_error(sim["local_rot"], ref["local_rot"], slice(1, None))),
            "ee": np.exp(-spec.alphas["ee"] * squared_distance_sum(sim["ee_heading"], ref["ee_heading"])),
            "root_pose": np.exp(-spec.alphas["root_pose"] * e_root_pose),
            "root_vel": np.exp(-(e_lin + spec.alphas["root_vel"] * e_ang)),
        }
        return weighted_total(spec, terms), terms
    raise ValueError(f"reward kind must be 'world' or 'local', got {kind!r}")


def imitation_reward(kind: str, spec: RewardSpec, sim: dict, ref: dict, parent: np.ndarray):
    """r_im for ``kind`` in {"world", "local"}: (reward (B,), {term: value (B,)}).

    The local root-velocity term is EgoPose's exp(−(‖Δv‖² + α_rv‖Δω‖²)) with α_rv = 0.1: the
    linear part has unit sharpness, so ``spec.alphas["root_vel"]`` scales the angular part only.
    The local pose term leaves out the root (body 0), whose rotation is in root_pose.
    """
    if kind not in ("world", "local"):
        raise ValueError(f"reward kind must be 'world' or 'local', got {kind!r}")
    return reward_from_features(kind, spec, reward_features(kind, sim, parent), reward_features(kind, ref, parent))
