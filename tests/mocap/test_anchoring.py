"""Anchoring the root path to the supports (rfc_gym.mocap.anchoring): a planted foot stays put,
the pose relative to the root is the captured one, flight is untouched."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import rfc_gym  # noqa: F401  (registers the env ids)
from rfc_gym.mocap.anchoring import anchor_root_path
from rfc_gym.mocap.reference import load_reference


def _origins(model, qpos, name):
    """Horizontal world position (T, 2) of body ``name`` by MuJoCo's forward kinematics."""
    d = mujoco.MjData(model)
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    out = []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        out.append(d.xpos[b, :2].copy())
    return np.array(out)


def _standing_pose(references):
    return references["cartwheel"].qpos[0].copy()  # both soles flat on the floor


def test_a_standing_body_whose_root_glides_is_held_in_place(references, humanoid08):
    """Both feet planted while the captured root glides 1 cm per frame along x: anchored, the
    feet (and so the root) stay put in every interior frame; heights, orientation and joint
    angles are the captured ones."""
    m = humanoid08.model
    T = 40
    q = np.repeat(_standing_pose(references)[None], T, axis=0)
    q[:, 0] += 0.01 * np.arange(T)
    anchored, report = anchor_root_path(m, q, 30.0)
    assert report["anchored"]
    np.testing.assert_array_equal(anchored[:, 2:], q[:, 2:])
    np.testing.assert_array_equal(anchored[0], q[0])
    for foot in ("lfoot", "rfoot"):
        before = _origins(m, q, foot)
        after = _origins(m, anchored, foot)
        inner = slice(8, T - 8)  # beyond the smoothing's reach (3 sigma) of the ends
        assert np.ptp(before[inner, 0]) > 0.2
        assert np.ptp(after[inner, 0]) < 1e-9
        assert np.ptp(after[inner, 1]) < 1e-9


def test_flight_keeps_the_captured_path(references, humanoid08):
    """No support within reach of the floor (the body 0.5 m up): nothing moves."""
    m = humanoid08.model
    T = 20
    q = np.repeat(_standing_pose(references)[None], T, axis=0)
    q[:, 2] += 0.5
    q[:, 0] += 0.05 * np.arange(T)
    anchored, _ = anchor_root_path(m, q, 30.0)
    np.testing.assert_allclose(anchored, q, atol=1e-12)


def test_the_cartwheels_standing_foot_and_hand_stop_sliding(references, humanoid08):
    """The cartwheel's left foot (frames 0–30, on the floor) and left hand (frames 34–42)
    travel 0.16 m and 0.10 m in the reference; anchored, under a third of that."""
    m = humanoid08.model
    ref = references["cartwheel"]
    anchored = load_reference("cartwheel", skeleton="08", anchor_root=True)
    np.testing.assert_array_equal(anchored.qpos[:, 2:], ref.qpos[:, 2:])
    assert not np.array_equal(anchored.qpos[:, :2], ref.qpos[:, :2])
    for body, (a, e) in {"lfoot": (0, 30), "lwrist": (34, 42)}.items():
        before = _origins(m, ref.qpos, body)
        after = _origins(m, anchored.qpos, body)
        slide_before = np.linalg.norm(before[e] - before[a])
        slide_after = np.linalg.norm(after[e] - after[a])
        assert slide_before > 0.09, (body, slide_before)
        assert slide_after < slide_before / 3, (body, slide_before, slide_after)
    # The reference's root-relative features are the captured ones.
    rel = lambda r: r.body_pos - r.body_pos[:, :1]  # noqa: E731
    np.testing.assert_allclose(rel(anchored), rel(ref), atol=1e-9)
    assert anchored.report["ground"]["anchor"]["root_path_ratio"] < 1.0


def test_the_env_kwarg(cmu_env):
    env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", anchor_root=True)
    assert env.unwrapped.reference.report["ground"]["anchor"]["anchored"]
    with pytest.raises(ValueError, match="anchor_root must be True or False"):
        gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", anchor_root="yes")
