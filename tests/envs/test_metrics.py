"""Imitation metrics on synthetic trajectories whose errors are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc_gym.metrics import (
    acceleration_error,
    aggregate,
    episode_metrics,
    mean_magnitude,
    total_magnitude,
    mpjpe,
    root_relative_mpjpe,
    rotation_error,
    success,
    velocity_error,
)
from rfc_gym.math3d import quat_mul

T, NB = 20, 5
RNG = np.random.default_rng(0)
# A moving reference: random body layout plus a smooth, non-linear root path.
t = np.arange(T)[:, None, None]
REF_POS = RNG.normal(size=(1, NB, 3)) * 0.3 + np.concatenate(
    [0.05 * t, 0.2 * np.sin(0.3 * t), 0.9 + 0.1 * np.cos(0.2 * t)], axis=-1
)
_q = RNG.normal(size=(T, NB, 4))
REF_QUAT = _q / np.linalg.norm(_q, axis=-1, keepdims=True)
UNIT_DIR = np.array([0.6, 0.0, 0.8])  # |(0.6, 0, 0.8)| = 1


def axis_angle_quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def test_constant_shift_10cm():
    sim = REF_POS + 0.10 * UNIT_DIR  # every body, every frame, 0.1 m away
    assert mpjpe(sim, REF_POS) == pytest.approx(100.0)
    assert root_relative_mpjpe(sim, REF_POS) == pytest.approx(0.0, abs=1e-9)
    assert velocity_error(sim, REF_POS) == pytest.approx(0.0, abs=1e-9)
    assert acceleration_error(sim, REF_POS) == pytest.approx(0.0, abs=1e-9)
    assert success(sim, REF_POS, completed=True)
    assert not success(sim, REF_POS, completed=False)  # fell / terminated early


def test_shift_beyond_threshold_fails():
    assert not success(REF_POS + 0.6 * UNIT_DIR, REF_POS, completed=True)
    # One body at one frame 0.6 m off is enough to fail; everything else perfect.
    sim = REF_POS.copy()
    sim[7, 3] += 0.6 * UNIT_DIR
    assert not success(sim, REF_POS, completed=True)
    assert success(sim, REF_POS, completed=True, success_threshold=0.7)


def test_root_relative_removes_only_the_root_motion():
    # All bodies shifted 10 cm, body 2 by 30 cm: relative to the root, body 2 is 20 cm off and
    # the other four 0 → (200 + 0 · 4) / 5 = 40 mm. Global: (4 · 100 + 300) / 5 = 140 mm.
    sim = REF_POS + 0.10 * UNIT_DIR
    sim[:, 2] += 0.20 * UNIT_DIR
    assert root_relative_mpjpe(sim, REF_POS) == pytest.approx(40.0)
    assert mpjpe(sim, REF_POS) == pytest.approx(140.0)


def test_linear_drift_1mm_per_frame():
    sim = REF_POS + 0.001 * t * UNIT_DIR  # error grows 1 mm each frame
    assert velocity_error(sim, REF_POS) == pytest.approx(1.0)
    assert acceleration_error(sim, REF_POS) == pytest.approx(0.0, abs=1e-9)
    assert mpjpe(sim, REF_POS) == pytest.approx((T - 1) / 2)  # mean of 0..19 mm = 9.5


def test_quadratic_drift_gives_acceleration_error():
    # e(t) = ½ t² mm → second difference ½((t+1)² − 2t² + (t−1)²) = 1 mm/frame².
    sim = REF_POS + 0.5e-3 * t**2 * UNIT_DIR
    assert acceleration_error(sim, REF_POS) == pytest.approx(1.0)


def test_known_rotation_error():
    r = axis_angle_quat([1.0, 2.0, -0.5], 0.3)
    sim = quat_mul(REF_QUAT, np.broadcast_to(r, REF_QUAT.shape))
    assert rotation_error(sim, REF_QUAT) == pytest.approx(0.3)
    assert rotation_error(-sim, REF_QUAT) == pytest.approx(0.3)  # q and −q are the same rotation
    # Root off by 1.0 rad, the others by 0.3: all bodies → (1.0 + 4 · 0.3) / 5 = 0.44.
    sim[:, 0] = quat_mul(REF_QUAT[:, 0], np.broadcast_to(axis_angle_quat([0, 0, 1], 1.0), (T, 4)))
    assert rotation_error(sim, REF_QUAT) == pytest.approx(0.44)
    assert rotation_error(sim, REF_QUAT, include_root=False) == pytest.approx(0.3)


def test_mean_residual_magnitudes():
    force = np.zeros((4, 2, 3))
    force[:, 0] = [3.0, 4.0, 0.0]  # 5 N on body 0, 0 N on body 1 → mean 2.5 N
    torque = np.zeros((4, 2, 3))
    torque[1, 1] = [0.0, 0.0, -8.0]  # 8 N·m once in 8 body-steps → 1 N·m
    assert mean_magnitude(force) == pytest.approx(2.5)
    assert mean_magnitude(torque) == pytest.approx(1.0)
    # Summed over the bodies: 5 N every step; the torque's 8 N·m in one of 4 steps → 2 N·m.
    assert total_magnitude(force) == pytest.approx(5.0)
    assert total_magnitude(torque) == pytest.approx(2.0)


def test_episode_metrics_and_aggregate():
    ok = episode_metrics(
        REF_POS + 0.10 * UNIT_DIR, REF_POS, REF_QUAT, REF_QUAT, completed=True, clip_length=T,
        residual_force=np.full((T, 1, 3), 2.0), residual_torque=np.zeros((T, 1, 3)),
    )
    assert ok["mpjpe_global_mm"] == pytest.approx(100.0)
    assert ok["rotation_error_rad"] == pytest.approx(0.0, abs=1e-6)
    assert ok["success"] is True and ok["completion"] == 1.0
    assert ok["residual_force_mean_n"] == pytest.approx(2.0 * math.sqrt(3))  # |(2, 2, 2)|
    # A fall after 10 of 20 frames, 0.3 m off everywhere, no residual arrays.
    fell = episode_metrics(
        REF_POS[:10] + 0.30 * UNIT_DIR, REF_POS[:10], REF_QUAT[:10], REF_QUAT[:10],
        completed=False, clip_length=T,
    )
    assert fell["success"] is False and fell["completion"] == 0.5
    assert "residual_force_mean_n" not in fell
    agg = aggregate([ok, fell])
    assert agg["num_episodes"] == 2
    assert agg["success_rate"] == 0.5 and agg["completed_rate"] == 0.5
    assert agg["mpjpe_global_mm"] == pytest.approx(200.0)  # (100 + 300) / 2
    assert agg["residual_force_mean_n"] == pytest.approx(2.0 * math.sqrt(3))  # only episode 1
    # A one-frame episode has no velocity error (NaN) and does not drag the mean.
    one = episode_metrics(REF_POS[:1], REF_POS[:1], REF_QUAT[:1], REF_QUAT[:1], True, T)
    assert math.isnan(one["velocity_error_mm_per_frame"])
    assert aggregate([ok, one])["velocity_error_mm_per_frame"] == pytest.approx(0.0, abs=1e-9)


def test_shape_errors_are_explained():
    with pytest.raises(ValueError, match=r"\(T, nb, 3\)"):
        mpjpe(REF_POS, REF_POS[:, :2])
    with pytest.raises(ValueError, match="clip_length"):
        episode_metrics(REF_POS, REF_POS, REF_QUAT, REF_QUAT, True, 0)
