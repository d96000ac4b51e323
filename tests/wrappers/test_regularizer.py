"""Residual regulariser: the formulas against hand-computed values, and the wrapper on a stub env.

The real RFC env is not used here (a minimal ``gymnasium.Env`` with the same layout attributes
stands in for it); the numbers below are worked out by hand in the comments.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from rfc_gym.wrappers.residual_regularizer import (
    ResidualRegularizer,
    explicit_regularizer,
    implicit_regularizer,
    residual_regularizer_from_action,
)

# Implicit: η = (0.1, −0.2, 0.3, 0, 0.5, −0.1)
# ‖η‖² = 0.01 + 0.04 + 0.09 + 0 + 0.25 + 0.01 = 0.40
ETA = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.1])
IMPLICIT_K1 = math.exp(-0.40)  # k_r = 1   → 0.670320...
IMPLICIT_K25 = math.exp(-1.00)  # k_r = 2.5 → 2.5 · 0.40 = 1.0 → 0.367879...

# Explicit, two residual bodies:
#   e_1 = (0.1, 0, 0)          ‖e_1‖² = 0.01
#   e_2 = (0, 0.2, −0.1)       ‖e_2‖² = 0.04 + 0.01 = 0.05        Σ‖e‖² = 0.06
#   ξ_1 = (0.3, 0, 0, 0, 0, 0.4)   ‖ξ_1‖² = 0.09 + 0.16 = 0.25
#   ξ_2 = (0, 0, 0.5, 0.1, 0, 0)   ‖ξ_2‖² = 0.25 + 0.01 = 0.26    Σ‖ξ‖² = 0.51
# k_f = 1, k_cp = 4: energy = 0.51 + 4 · 0.06 = 0.75 → exp(−0.75) = 0.472366...
# k_f = 2, k_cp = 0: energy = 1.02                    → exp(−1.02)
E = np.array([[0.1, 0.0, 0.0], [0.0, 0.2, -0.1]])
XI = np.array([[0.3, 0.0, 0.0, 0.0, 0.0, 0.4], [0.0, 0.0, 0.5, 0.1, 0.0, 0.0]])
EXPLICIT_DEFAULT = math.exp(-0.75)
EXPLICIT_KF2_KCP0 = math.exp(-1.02)


def test_implicit_formula():
    assert implicit_regularizer(ETA) == pytest.approx(IMPLICIT_K1, rel=1e-12)
    assert implicit_regularizer(ETA, k_r=2.5) == pytest.approx(IMPLICIT_K25, rel=1e-12)
    assert implicit_regularizer(np.zeros(6)) == 1.0


def test_explicit_formula():
    assert explicit_regularizer(E, XI) == pytest.approx(EXPLICIT_DEFAULT, rel=1e-12)
    assert explicit_regularizer(E, XI, k_f=2.0, k_cp=0.0) == pytest.approx(EXPLICIT_KF2_KCP0, rel=1e-12)


def test_formulas_batch_over_leading_axes():
    # Batch of 3 steps: the hand-computed case, all zeros (r = 1), and the hand case again.
    e = np.stack([E, np.zeros_like(E), E])
    xi = np.stack([XI, np.zeros_like(XI), XI])
    np.testing.assert_allclose(explicit_regularizer(e, xi), [EXPLICIT_DEFAULT, 1.0, EXPLICIT_DEFAULT], rtol=1e-12)
    eta = np.stack([ETA, np.zeros(6)])[None]  # (1, 2, 6)
    np.testing.assert_allclose(implicit_regularizer(eta), [[IMPLICIT_K1, 1.0]], rtol=1e-12)


def test_from_action_splits_the_env_layout():
    joints = np.array([0.9, -0.9, 0.5])  # ignored by the regulariser
    explicit_action = np.concatenate([joints, E[0], XI[0], E[1], XI[1]])
    assert residual_regularizer_from_action(explicit_action, "explicit", 3, 2) == pytest.approx(EXPLICIT_DEFAULT)
    implicit_action = np.concatenate([joints, ETA])
    assert residual_regularizer_from_action(implicit_action, "implicit", 3) == pytest.approx(IMPLICIT_K1)
    with pytest.raises(ValueError, match="18 components"):
        residual_regularizer_from_action(explicit_action[:-1], "explicit", 3, 2)


class StubRFCEnv(gym.Env):
    """Minimal stand-in for an RFC env: constant reward 2.0, the layout attributes, Box[-1, 1]."""

    INNER_REWARD = 2.0

    def __init__(self, residual_mode: str, num_joint_actions: int, residual_body_names: list[str]):
        self.residual_mode = residual_mode
        self.num_joint_actions = num_joint_actions
        self.residual_body_names = residual_body_names
        per = {"none": 0, "implicit": 6, "explicit": 9 * len(residual_body_names)}[residual_mode]
        self.action_space = gym.spaces.Box(-1.0, 1.0, (num_joint_actions + per,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2), {}

    def step(self, action):
        return np.zeros(2), self.INNER_REWARD, False, False, {"reward_pose": 0.5}


def test_wrapper_explicit_reward_and_info():
    env = ResidualRegularizer(StubRFCEnv("explicit", 2, ["lfoot", "rfoot"]))
    env.reset(seed=0)
    action = np.concatenate([[0.7, -0.7], E[0], XI[0], E[1], XI[1]])
    _, reward, _, _, info = env.step(action)
    assert info["reward_residual"] == pytest.approx(EXPLICIT_DEFAULT)
    assert reward == pytest.approx(2.0 + 0.1 * EXPLICIT_DEFAULT)  # 2.047236...
    assert info["reward_pose"] == 0.5  # inner info kept


def test_wrapper_implicit_reward_uses_clipped_action():
    env = ResidualRegularizer(StubRFCEnv("implicit", 1, ["root"]), w_reg=0.5)
    env.reset(seed=0)
    # Residual force x = 3 is clipped to 1 (the env applies 1): ‖η‖² = 1 → r_reg = exp(−1).
    # The out-of-range joint action (−5) is not part of the regulariser at all.
    _, reward, _, _, info = env.step(np.array([-5.0, 3.0, 0, 0, 0, 0, 0]))
    assert info["reward_residual"] == pytest.approx(math.exp(-1.0))
    assert reward == pytest.approx(2.0 + 0.5 * math.exp(-1.0))
    # Zero residual: r_reg = 1.
    _, reward, _, _, info = env.step(np.zeros(7))
    assert info["reward_residual"] == 1.0 and reward == pytest.approx(2.5)


def test_wrapper_refuses_no_residual():
    with pytest.raises(ValueError, match="NoResidual env has no residual to regularise"):
        ResidualRegularizer(StubRFCEnv("none", 3, []))


def test_wrapper_refuses_mismatched_layout_and_bad_weights():
    stub = StubRFCEnv("explicit", 2, ["lfoot", "rfoot"])
    stub.residual_body_names = ["lfoot"]  # layout says 2 + 9, action space has 2 + 18
    with pytest.raises(ValueError, match="needs 11"):
        ResidualRegularizer(stub)
    with pytest.raises(ValueError, match="w_reg"):
        ResidualRegularizer(StubRFCEnv("implicit", 1, ["root"]), w_reg=-0.1)
    with pytest.raises(ValueError, match="residual_mode"):
        ResidualRegularizer(gym.make("Pendulum-v1"))
