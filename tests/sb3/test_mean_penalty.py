"""The penalty on the policy's mean residual: RFCPolicy.set_mean_penalty and ResidualMeanPenalty."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

import rfc_gym  # noqa: F401
from rfc_gym.sb3.schedules import ResidualMeanPenalty
from rfc_gym.sb3.policy import RFCPolicy


def _policy(seed: int = 0) -> RFCPolicy:
    th.manual_seed(seed)
    obs = spaces.Box(-np.inf, np.inf, (5,), np.float32)
    act = spaces.Box(-1.0, 1.0, (8,), np.float32)
    return RFCPolicy(obs, act, lambda _: 1e-3, net_arch={"pi": [16], "vf": [16]})


def _actor_grads(policy: RFCPolicy) -> list[th.Tensor]:
    return [p.grad.clone() for p in policy.actor_parameters()]


def test_the_penalty_gradient_is_that_of_the_loss_term():
    """evaluate_actions with a penalty on dims 5–7 gives the actor exactly the gradient of
    −mean(log π) + mean_b Σ_i c_i μ_{b,i}², the term written out here on the mean from a second,
    identical policy without the penalty."""
    obs = th.randn(16, 5, generator=th.Generator().manual_seed(1))
    actions = th.rand(16, 8, generator=th.Generator().manual_seed(2)) * 2 - 1
    idx, coef = th.tensor([5, 6, 7]), th.tensor([0.3, 0.5, 2.0])

    with_penalty = _policy()
    with_penalty.set_mean_penalty(idx, coef)
    _, log_prob, _ = with_penalty.evaluate_actions(obs, actions)
    (-log_prob.mean()).backward()

    by_hand = _policy()
    _, log_prob, _ = by_hand.evaluate_actions(obs, actions)
    mean = by_hand.get_distribution(obs).distribution.mean
    term = (coef * mean[:, idx] ** 2).sum(dim=1).mean()
    (-log_prob.mean() + term).backward()

    for got, want in zip(_actor_grads(with_penalty), _actor_grads(by_hand)):
        th.testing.assert_close(got, want, rtol=1e-5, atol=1e-7)
    assert with_penalty.pop_mean_penalty_stats() == [pytest.approx(float(term.detach()), rel=1e-5)]
    assert with_penalty.pop_mean_penalty_stats() == []

    # Removed: the plain gradient again.
    plain, removed = _policy(), _policy()
    removed.set_mean_penalty(idx, coef)
    removed.set_mean_penalty(None)
    for p in (plain, removed):
        _, log_prob, _ = p.evaluate_actions(obs, actions)
        (-log_prob.mean()).backward()
    for got, want in zip(_actor_grads(removed), _actor_grads(plain)):
        th.testing.assert_close(got, want)


def test_the_magnitude_penalty_gradient_is_that_of_its_loss_term():
    """The magnitude form on dims 2–7 (two 3-vectors, a force and a torque) gives the actor the
    gradient of −mean(log π) + mean_b Σ_g c_g (√(‖μ_{b,g}‖² + ε²) − ε), written out by hand."""
    obs = th.randn(16, 5, generator=th.Generator().manual_seed(3))
    actions = th.rand(16, 8, generator=th.Generator().manual_seed(4)) * 2 - 1
    idx, coef, eps = th.arange(2, 8), th.tensor([0.4] * 3 + [0.05] * 3), 0.02

    with_penalty = _policy()
    with_penalty.set_mean_penalty(idx, coef, magnitude_eps=eps)
    _, log_prob, _ = with_penalty.evaluate_actions(obs, actions)
    (-log_prob.mean()).backward()

    by_hand = _policy()
    _, log_prob, _ = by_hand.evaluate_actions(obs, actions)
    mean = by_hand.get_distribution(obs).distribution.mean
    force = th.sqrt((mean[:, 2:5] ** 2).sum(dim=1) + eps**2) - eps
    torque = th.sqrt((mean[:, 5:8] ** 2).sum(dim=1) + eps**2) - eps
    term = (0.4 * force + 0.05 * torque).mean()
    (-log_prob.mean() + term).backward()

    for got, want in zip(_actor_grads(with_penalty), _actor_grads(by_hand)):
        th.testing.assert_close(got, want, rtol=1e-5, atol=1e-7)
    assert with_penalty.pop_mean_penalty_stats() == [pytest.approx(float(term.detach()), rel=1e-5)]


def test_the_magnitude_form_costs_a_burst_like_a_steady_push_of_the_same_mean():
    """Why the form exists: 10 samples with one at length 1 and nine at 0 against ten at 0.1.
    Squared, the burst costs 10 times more; by magnitude both cost the same (to within ε)."""
    policy = _policy()
    burst = th.zeros(10, 8)
    burst[0, 2] = 1.0
    steady = th.zeros(10, 8)
    steady[:, 2] = 0.1
    cost = {}
    for form, eps in (("squared", None), ("magnitude", 1e-4)):
        policy.set_mean_penalty(th.arange(2, 5), th.ones(3), magnitude_eps=eps)
        for name, mean in (("burst", burst), ("steady", steady)):
            policy._add_mean_penalty_gradient(mean.clone().requires_grad_())
            cost[form, name] = policy.pop_mean_penalty_stats()[0]
    assert cost["squared", "burst"] == pytest.approx(10 * cost["squared", "steady"])
    assert cost["magnitude", "burst"] == pytest.approx(cost["magnitude", "steady"], rel=1e-3)
    assert cost["magnitude", "burst"] == pytest.approx(0.1, rel=1e-3)


@pytest.mark.parametrize("n, coef, eps", [(3, [1.0, 1.0, 1.0], 0.0), (3, [1.0, 1.0, 1.0], float("nan")),
                                          (4, [1.0] * 4, 0.01), (6, [1.0, 1.0, 0.5, 1.0, 1.0, 1.0], 0.01)])
def test_the_magnitude_form_refuses_what_is_not_3_vectors(n, coef, eps):
    with pytest.raises(ValueError, match="set_mean_penalty: .*magnitude"):
        _policy().set_mean_penalty(th.arange(n), th.tensor(coef), magnitude_eps=eps)


@pytest.mark.parametrize("coef", [[-1.0], [float("nan")], [1.0, 2.0]])
def test_set_mean_penalty_refuses_bad_coefficients(coef):
    with pytest.raises(ValueError, match="set_mean_penalty"):
        _policy().set_mean_penalty(th.tensor([6]), th.tensor(coef))


def test_the_weight_is_off_then_ramps_linearly_then_holds():
    ramp = ResidualMeanPenalty(weight=0.1, start=1e6, end=3e6)
    assert ramp.weight_at(0) == 0 and ramp.weight_at(1e6) == 0
    assert ramp.weight_at(1.5e6) == pytest.approx(0.025) and ramp.weight_at(2e6) == pytest.approx(0.05)
    assert ramp.weight_at(3e6) == 0.1 and ramp.weight_at(9e6) == 0.1
    step = ResidualMeanPenalty(weight=0.2, start=64)
    assert [step.weight_at(x) for x in (32, 63, 64, 96)] == [0, 0, 0.2, 0.2]


@pytest.mark.parametrize("kwargs", [{"weight": -0.1}, {"weight": float("nan")}, {"start": -1.0},
                                    {"start": 2e6, "end": 1e6}, {"torque_weight": -1.0},
                                    {"torque_weight": float("inf")}, {"form": "cubic"}])
def test_the_callback_refuses_bad_settings(kwargs):
    with pytest.raises(ValueError, match="ResidualMeanPenalty"):
        ResidualMeanPenalty(**kwargs)


class _Capture(BaseCallback):
    """After each rollout (following the penalty callback): the coefficient it set, the std of
    the rollout's advantages, and the mean |residual| of the policy's mean on the rollout."""

    def __init__(self, first: int):
        super().__init__()
        self.first = first
        self.rollouts: list[tuple[int, th.Tensor | None, float, float]] = []
        self.eps: list[float | None] = []

    def _on_rollout_end(self) -> None:
        policy = self.model.policy
        penalty = policy._mean_penalty
        buf = self.model.rollout_buffer
        obs = th.as_tensor(buf.observations.reshape(-1, buf.observations.shape[-1]))
        with th.no_grad():
            mean = policy.get_distribution(obs).distribution.mean
        self.rollouts.append((self.num_timesteps, None if penalty is None else penalty[1].clone(),
                              float(np.std(buf.advantages)), float(mean[:, self.first:].abs().mean())))
        self.eps.append(policy._mean_penalty_eps)

    def _on_step(self) -> bool:
        return True


def _run(tmp_path, weight: float, start: float = 0.0, timesteps: int = 96, torque_weight: float = 1.0,
         form: str = "squared", capture_eps: list | None = None):
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    nj = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel").unwrapped.num_joint_actions
    capture = _Capture(nj)
    penalty = ResidualMeanPenalty(weight=weight, start=start, torque_weight=torque_weight, form=form)
    cfg = tiny_train_config(tmp_path / f"run-{weight}-{start}-{torque_weight}-{form}", timesteps=timesteps, eval_every=0,
                            env_kwargs={"residual_scale": 1000, "residual_bound": 1},
                            extra_callbacks=[penalty, capture])
    result = train(cfg)
    if capture_eps is not None:
        capture_eps.extend(capture.eps)
    return capture.rollouts, result


def test_train_sets_the_coefficient_from_the_unit_and_the_advantages(tmp_path):
    """In a real tiny rfc-gym train run (×1000 N per unit): from ``start`` on, each update's
    coefficient on the six wrench dims is w · k_r · (1000 / 100)² / std(advantages); before it,
    no penalty."""
    rollouts, _ = _run(tmp_path, weight=0.1, start=64)
    assert [r[0] for r in rollouts] == [32, 64, 96]
    assert rollouts[0][1] is None  # 32 samples < start
    for _, coef, adv_std, _ in rollouts[1:]:
        assert coef is not None and coef.shape == (6,)
        np.testing.assert_allclose(coef.numpy(), 0.1 * 1.0 * 10.0 ** 2 / adv_std, rtol=1e-5)


def test_torque_weight_scales_only_the_torque_components(tmp_path):
    """Implicit's wrench is (force, torque) in the heading frame: with torque_weight 0.1 the last
    three of the six coefficients are a tenth of the first three, which keep the full weight."""
    rollouts, _ = _run(tmp_path, weight=0.1, timesteps=64, torque_weight=0.1)
    for _, coef, adv_std, _ in rollouts:
        full = 0.1 * 1.0 * 10.0 ** 2 / adv_std
        np.testing.assert_allclose(coef.numpy(), [full] * 3 + [0.1 * full] * 3, rtol=1e-5)


def test_the_magnitude_form_is_per_paper_unit_of_length(tmp_path):
    """form="magnitude" (×1000 N per unit): the coefficient is w · (1000 / 100) / std(advantages)
    per action unit of length (no k: it is not the regulariser's exponent), the torque's scaled by
    torque_weight, and ε is 1 N = 0.001 action units."""
    eps: list = []
    rollouts, _ = _run(tmp_path, weight=0.15, timesteps=64, torque_weight=0.1, form="magnitude", capture_eps=eps)
    for _, coef, adv_std, _ in rollouts:
        full = 0.15 * 10.0 / adv_std
        np.testing.assert_allclose(coef.numpy(), [full] * 3 + [0.1 * full] * 3, rtol=1e-5)
    assert eps == [pytest.approx(1.0 / 1000)] * len(rollouts)


def test_a_heavy_penalty_drives_the_mean_residual_to_zero(tmp_path):
    """The penalty acts: after a few updates with a heavy weight the policy's mean residual on
    the rollout's states is a small fraction of the unpenalised run's (same seed, same samples
    up to the first update)."""
    free, _ = _run(tmp_path, weight=0.0, timesteps=128)
    heavy, _ = _run(tmp_path, weight=1e3, timesteps=128)
    assert free[0][3] == pytest.approx(heavy[0][3])  # identical until the first update
    # 30 Adam steps at the recipe's lr 5e-5 bound how far it can go (about half the initial mean).
    # The unpenalised mean grows under the updates.
    assert heavy[-1][3] < 0.4 * free[-1][3], (heavy[-1][3], free[-1][3])
    assert heavy[-1][3] < 0.6 * heavy[0][3], (heavy[-1][3], heavy[0][3])  # below the initial policy's
    assert math.isfinite(heavy[-1][3])


def test_the_penalty_refuses_the_no_residual_env(tmp_path):
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    cfg = tiny_train_config(tmp_path / "run", env_id="RFCHumanoid-NoResidual-v0", timesteps=32, eval_every=0,
                            extra_callbacks=[ResidualMeanPenalty()])
    with pytest.raises(ValueError, match="needs an env with a residual force"):
        train(cfg)


def test_rl_zoo_style_envs(tmp_path):
    """RL Zoo's envs (DummyVecEnv of gym.make + ResidualRegularizer + Monitor) and a plain SB3 PPO
    with RFCPolicy: the unit comes from the sub-envs, k_r is the paper's."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from rfc_gym.wrappers.residual_regularizer import ResidualRegularizer

    make = lambda: Monitor(ResidualRegularizer(gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel",  # noqa: E731
                                                        residual_scale=500, residual_bound=1)))
    venv = DummyVecEnv([make] * 2)
    capture = _Capture(venv.envs[0].unwrapped.num_joint_actions)
    model = PPO(RFCPolicy, venv, n_steps=16, batch_size=32, n_epochs=1, device="cpu", seed=0)
    model.learn(64, callback=[ResidualMeanPenalty(weight=0.1), capture])
    for _, coef, adv_std, _ in capture.rollouts:
        np.testing.assert_allclose(coef.numpy(), 0.1 * 5.0 ** 2 / adv_std, rtol=1e-5)
    assert model.policy._mean_penalty is None  # removed at the end of training
