"""RFCPolicy on a real Gymnasium env (Pendulum-v1): architecture, fixed std, per-network lr.

The learning-rate tests rely on a property of Adam: on its first step the update of every
parameter is ``lr * g / (|g| + eps)``, i.e. ``lr * sign(g)`` when eps is negligible. With
``eps = 1e-12`` (test only) each parameter that received a gradient moves by exactly its
group's learning rate, so the median |Δθ| of the actor and critic layers *is* their lr.
``n_steps = batch_size = 64`` and ``n_epochs = 1`` make one PPO update exactly one Adam step.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from torch import nn

from rfc_gym.sb3.policy import GradClipMixin, LRScaledAdam, LRScaleMixin, RFCPolicy

ACTOR_LR = 5e-5  # the paper's policy learning rate
CRITIC_LR = 3e-4  # the paper's value learning rate
TINY_EPS = 1e-12  # makes Adam's first step exactly lr * sign(grad)
REL_TOL = 0.10  # the brief's tolerance on learning-rate ratios


def make_model(learning_rate=ACTOR_LR, eps: float | None = TINY_EPS, **policy_kwargs) -> PPO:
    if eps is not None:
        policy_kwargs.setdefault("optimizer_kwargs", {"eps": eps})
    return PPO(
        RFCPolicy,
        gym.make("Pendulum-v1"),
        n_steps=64,
        batch_size=64,
        n_epochs=1,
        learning_rate=learning_rate,
        policy_kwargs=policy_kwargs,
        seed=0,
        device="cpu",
    )


# Parameter names of each network, written out independently of the policy's own grouping.
ACTOR_PREFIXES = ("mlp_extractor.policy_net.", "action_net.")
CRITIC_PREFIXES = ("mlp_extractor.value_net.", "value_net.")


def snapshot(model: PPO) -> dict[str, th.Tensor]:
    return {n: p.detach().clone() for n, p in model.policy.named_parameters()}


def median_step(model: PPO, before: dict[str, th.Tensor], prefixes: tuple[str, ...]) -> float:
    """Median |Δθ| over the parameters (that moved) of the layers named by ``prefixes``."""
    deltas = [
        (p.detach() - before[n]).abs().flatten()
        for n, p in model.policy.named_parameters()
        if n.startswith(prefixes)
    ]
    d = th.cat(deltas)
    moved = d[d > 0]
    assert moved.numel() > 0.5 * d.numel(), "most parameters should receive a gradient"
    return float(moved.median())


def test_architecture_matches_paper():
    policy = make_model(eps=None).policy
    for net in (policy.mlp_extractor.policy_net, policy.mlp_extractor.value_net):
        linears = [m for m in net if isinstance(m, nn.Linear)]
        assert [(m.in_features, m.out_features) for m in linears] == [(3, 512), (512, 256)]
        assert sum(isinstance(m, nn.ReLU) for m in net) == 2
    assert policy.action_net.in_features == 256 and policy.value_net.in_features == 256
    actor = {id(p) for n, p in policy.named_parameters() if n.startswith(ACTOR_PREFIXES)}
    critic = {id(p) for n, p in policy.named_parameters() if n.startswith(CRITIC_PREFIXES)}
    assert actor and critic and not actor & critic
    assert policy.share_features_extractor is False
    assert policy.pi_features_extractor is not policy.vf_features_extractor
    # log_std: fixed at ln 0.1, not trainable, in no optimizer group; SB3's Adam eps kept.
    assert not policy.log_std.requires_grad
    assert np.allclose(policy.log_std.detach().numpy(), math.log(0.1))
    grouped = {id(p) for g in policy.optimizer.param_groups for p in g["params"]}
    assert id(policy.log_std) not in grouped
    assert grouped == actor | critic
    assert isinstance(policy.optimizer, LRScaledAdam)
    assert all(g["eps"] == 1e-5 for g in policy.optimizer.param_groups)


def test_std_stays_fixed_through_learning():
    model = make_model(eps=None)  # the real optimizer settings
    log_std_before = model.policy.log_std.detach().clone()
    model.learn(total_timesteps=192)  # three PPO updates
    assert th.equal(model.policy.log_std.detach(), log_std_before)
    obs = th.as_tensor(np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -2.0]], dtype=np.float32))
    std = model.policy.get_distribution(obs).distribution.stddev
    assert th.allclose(std, th.full_like(std, 0.1), rtol=1e-6)


def test_one_step_moves_actor_and_critic_by_their_learning_rates():
    model = make_model()
    before = snapshot(model)
    model.learn(total_timesteps=64)  # exactly one Adam step
    actor = median_step(model, before, ACTOR_PREFIXES)
    critic = median_step(model, before, CRITIC_PREFIXES)
    assert actor == pytest.approx(ACTOR_LR, rel=REL_TOL)
    assert critic == pytest.approx(CRITIC_LR, rel=REL_TOL)
    assert critic / actor == pytest.approx(6.0, rel=REL_TOL)
    # What SB3 wrote (and logs) is restored after the step.
    assert all(g["lr"] == ACTOR_LR for g in model.policy.optimizer.param_groups)


def test_linear_schedule_scales_both_and_keeps_ratio():
    # One update happens at progress_remaining = 0 (64 of 64 steps collected): lr = 0.2 * 5e-5.
    model = make_model(learning_rate=lambda p: ACTOR_LR * (0.2 + 0.8 * p))
    before = snapshot(model)
    model.learn(total_timesteps=64)
    actor = median_step(model, before, ACTOR_PREFIXES)
    critic = median_step(model, before, CRITIC_PREFIXES)
    assert actor == pytest.approx(0.2 * ACTOR_LR, rel=REL_TOL)
    assert critic == pytest.approx(0.2 * CRITIC_LR, rel=REL_TOL)
    assert critic / actor == pytest.approx(6.0, rel=REL_TOL)


def test_save_load_round_trip_keeps_actions_std_and_ratio(tmp_path):
    model = make_model()
    model.learn(total_timesteps=64)
    path = tmp_path / "rfc_ppo.zip"
    model.save(path)
    loaded = PPO.load(path, env=gym.make("Pendulum-v1"), device="cpu")
    assert isinstance(loaded.policy, RFCPolicy)
    obs = np.random.default_rng(0).uniform(-1, 1, size=(16, 3)).astype(np.float32)
    a0, _ = model.predict(obs, deterministic=True)
    a1, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a0, a1)
    assert not loaded.policy.log_std.requires_grad
    log_std = loaded.policy.log_std.detach().clone()
    # Adam's moments came back too ...
    saved_state = model.policy.optimizer.state_dict()["state"]
    loaded_state = loaded.policy.optimizer.state_dict()["state"]
    assert saved_state.keys() == loaded_state.keys() and len(saved_state) > 0
    for k in saved_state:
        assert th.equal(saved_state[k]["exp_avg"], loaded_state[k]["exp_avg"])
    # ... and training continues at 5e-5 / 3e-4. Forget the moments so that the next update is
    # again a first Adam step, whose size is exactly the learning rate of each group.
    loaded.policy.optimizer.state.clear()
    before = snapshot(loaded)
    loaded.learn(total_timesteps=64, reset_num_timesteps=False)
    assert median_step(loaded, before, ACTOR_PREFIXES) == pytest.approx(ACTOR_LR, rel=REL_TOL)
    assert median_step(loaded, before, CRITIC_PREFIXES) == pytest.approx(CRITIC_LR, rel=REL_TOL)
    assert th.equal(loaded.policy.log_std.detach(), log_std)


def test_value_lr_gives_absolute_critic_rate():
    model = make_model(value_lr=1e-4)
    assert model.policy.value_lr_ratio == pytest.approx(2.0)
    before = snapshot(model)
    model.learn(total_timesteps=64)
    assert median_step(model, before, CRITIC_PREFIXES) == pytest.approx(1e-4, rel=REL_TOL)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(value_lr=1e-4, value_lr_ratio=2.0), "not both"),
        (dict(optimizer_class=th.optim.Adam), "lr_scale"),
        (dict(value_lr_ratio=-1.0), "positive"),
    ],
)
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_model(eps=None, **kwargs)


def test_rollout_forward_is_the_fixed_std_gaussian():
    """The rollout's forward (written out for speed) against torch.distributions.Normal with
    std 0.1: its log-probabilities, its deterministic action (the mean = SB3's mode) and the
    spread of its samples; the value is the critic's."""
    model = make_model()
    policy = model.policy
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(4000, 3)), dtype=th.float32)
    with th.no_grad():
        actions, values, log_prob = policy(obs)
        mean = policy.get_distribution(obs).mode()
        expected = th.distributions.Normal(mean, th.full_like(mean, 0.1)).log_prob(actions).sum(-1)
        np.testing.assert_allclose(log_prob.numpy(), expected.numpy(), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(values.numpy(), policy.predict_values(obs).numpy(), rtol=1e-6)
        det, _, det_log_prob = policy(obs, deterministic=True)
        np.testing.assert_array_equal(det.numpy(), mean.numpy())
        # At the mean each of the d dims has density 1 / (0.1·√(2π)).
        d = mean.shape[1]
        np.testing.assert_allclose(det_log_prob.numpy(), -d * math.log(0.1 * math.sqrt(2 * math.pi)), rtol=1e-6)
        noise = (actions - mean).numpy()
    assert actions.shape == (4000, 1)
    assert abs(noise.std() - 0.1) < 0.005 and abs(noise.mean()) < 0.005  # 4000 samples: σ/√n ≈ 0.0016


def test_update_path_matches_sb3_in_float32():
    """evaluate_actions, get_distribution and predict_values (ours) against SB3's own
    ActorCriticPolicy methods on the same weights."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    policy = make_model().policy
    rng = np.random.default_rng(1)
    obs = th.as_tensor(rng.normal(size=(256, 3)), dtype=th.float32)
    actions = th.as_tensor(rng.uniform(-1, 1, size=(256, 1)), dtype=th.float32)
    with th.no_grad():
        values, log_prob, entropy = policy.evaluate_actions(obs, actions)
        s_values, s_log_prob, s_entropy = ActorCriticPolicy.evaluate_actions(policy, obs, actions)
        np.testing.assert_allclose(values.numpy(), s_values.numpy(), rtol=1e-6)
        np.testing.assert_allclose(log_prob.numpy(), s_log_prob.numpy(), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(entropy.numpy(), s_entropy.numpy(), rtol=1e-6)
        # Entropy of N(μ, 0.1²) in one dimension: ½ ln(2πe · 0.01).
        np.testing.assert_allclose(entropy.numpy(), 0.5 * math.log(2 * math.pi * math.e * 0.01), rtol=1e-6)
        mode = policy.get_distribution(obs).mode()
        np.testing.assert_allclose(mode.numpy(), ActorCriticPolicy.get_distribution(policy, obs).mode().numpy(), rtol=1e-6)
        np.testing.assert_allclose(policy.predict_values(obs).numpy(), s_values.numpy(), rtol=1e-6)


def test_bfloat16_compute(tmp_path):
    """compute_dtype="bfloat16": the networks multiply in bfloat16 (the mean moves by about
    bfloat16's resolution from the float32 one, no more), the rollout and the update evaluate
    the same function (PPO's ratio starts at 1), outputs are float32, it survives save/load."""
    model = make_model(compute_dtype="bfloat16")
    policy = model.policy
    reference = make_model().policy  # float32 twin with the same weights
    reference.load_state_dict(policy.state_dict())
    obs = th.as_tensor(np.random.default_rng(2).normal(size=(512, 3)), dtype=th.float32)
    with th.no_grad():
        actions, values, log_prob = policy(obs)
        assert actions.dtype == values.dtype == log_prob.dtype == th.float32
        v, lp, _ = policy.evaluate_actions(obs, actions)
        np.testing.assert_allclose(lp.numpy(), log_prob.numpy(), rtol=0, atol=1e-5)
        np.testing.assert_allclose(v.numpy(), values.numpy(), rtol=0, atol=1e-6)
        low = policy.get_distribution(obs).mode()
        high = reference.get_distribution(obs).mode()
        diff = (low - high).abs().max().item()
        # Three bfloat16-rounded layers: errors of a few 2^-8 relative, but not zero.
        assert 0.0 < diff < 0.05 * max(high.abs().max().item(), 1e-3)
    model.learn(64)  # trains in bfloat16 without dtype errors
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    assert loaded.policy.compute_dtype == "bfloat16"
    with th.no_grad():
        np.testing.assert_array_equal(
            loaded.policy.get_distribution(obs).mode().numpy(), model.policy.get_distribution(obs).mode().numpy()
        )
    with pytest.raises(ValueError, match="compute_dtype must be one of float32, bfloat16"):
        make_model(compute_dtype="float16")


def test_gsde_refused():
    with pytest.raises(ValueError, match="use_sde"):
        PPO(RFCPolicy, gym.make("Pendulum-v1"), use_sde=True, n_steps=64, batch_size=64, device="cpu")


ZOO_YAML = """\
Pendulum-v1:
  policy: 'rfc_gym.sb3.policy.RFCPolicy'
  n_timesteps: 64
  n_envs: 1
  n_steps: 64
  batch_size: 64
  n_epochs: 1
  learning_rate: !!float 5e-5
  policy_kwargs: "dict(value_lr_ratio=6.0, net_arch=dict(pi=[512, 256], vf=[512, 256]), activation_fn=nn.ReLU)"
"""


def test_rl_zoo_builds_the_policy_from_yaml(tmp_path):
    exp_manager = pytest.importorskip("rl_zoo3.exp_manager")
    import argparse

    config = tmp_path / "ppo.yml"
    config.write_text(ZOO_YAML)
    manager = exp_manager.ExperimentManager(
        argparse.Namespace(), "ppo", "Pendulum-v1", str(tmp_path / "logs"),
        config=str(config), verbose=0, device="cpu",
    )
    model, _ = manager.setup_experiment()
    policy = model.policy
    assert type(policy) is RFCPolicy
    assert policy.value_lr_ratio == pytest.approx(6.0)
    assert [g["lr"] * g["lr_scale"] for g in policy.optimizer.param_groups] == pytest.approx(
        [ACTOR_LR, CRITIC_LR]
    )
    assert policy.action_std == pytest.approx(0.1, rel=1e-6)
    model.env.close()


# ----------------------------------------------------------------- actor-only gradient clipping
# The original RFC clipped the policy network's gradient norm at 40 and never the critic's. The
# checks below set gradients of known norm by hand and compare the optimizer's update with an
# independent one: torch.nn.utils.clip_grad_norm_ applied by hand to a copy, then a plain torch
# optimizer with the same per-network learning rates.

CLIP_NORM = 40.0


class ClippedSGD(GradClipMixin, LRScaleMixin, th.optim.SGD):
    """SGD honouring the same per-group keys: its update is lr * g, so any change of the
    gradient's scale shows up one to one (Adam's first step would hide it: lr * sign(g))."""


def _policy(**kwargs) -> RFCPolicy:
    env = gym.make("Pendulum-v1")
    return RFCPolicy(env.observation_space, env.action_space, lambda _: ACTOR_LR, **kwargs)


def _known_gradients(params: list[th.Tensor], norm: float, generator: th.Generator) -> list[th.Tensor]:
    """Random gradients for ``params`` whose joint L2 norm is exactly ``norm``."""
    grads = [th.randn(p.shape, generator=generator) for p in params]
    total = math.sqrt(sum(float((g**2).sum()) for g in grads))
    return [g * (norm / total) for g in grads]


def _named(policy: RFCPolicy, prefixes: tuple[str, ...]) -> list[tuple[str, th.Tensor]]:
    return [(n, p) for n, p in policy.named_parameters() if n.startswith(prefixes) and p.requires_grad]


@pytest.mark.parametrize("optimizer", ["sgd", "adam"])
def test_actor_gradient_clipped_at_40_critic_untouched(optimizer: str):
    """Two steps with hand-set gradients (norms 100 then 10 on both networks, so the first is
    clipped for the actor and the second is not) against a manual clip_grad_norm_ + torch
    optimizer on a copy of the parameters."""
    kwargs = dict(optimizer_class=ClippedSGD, optimizer_kwargs={}) if optimizer == "sgd" else {}
    policy = _policy(**kwargs)
    assert policy.actor_max_grad_norm == CLIP_NORM and policy.critic_max_grad_norm is None
    actor = _named(policy, ("pi_features_extractor.",) + ACTOR_PREFIXES)
    critic = _named(policy, ("vf_features_extractor.",) + CRITIC_PREFIXES)
    # The reference: independent copies of the tensors and a stock torch optimizer.
    ref_actor = [p.detach().clone().requires_grad_(True) for _, p in actor]
    ref_critic = [p.detach().clone().requires_grad_(True) for _, p in critic]
    if optimizer == "sgd":
        ref_opt = th.optim.SGD([{"params": ref_actor, "lr": ACTOR_LR}, {"params": ref_critic, "lr": CRITIC_LR}])
    else:
        ref_opt = th.optim.Adam(
            [{"params": ref_actor, "lr": ACTOR_LR}, {"params": ref_critic, "lr": CRITIC_LR}], eps=1e-5
        )
    gen = th.Generator().manual_seed(0)
    for norm in (100.0, 10.0):
        ga = _known_gradients([p for _, p in actor], norm, gen)
        gc = _known_gradients([p for _, p in critic], norm, gen)
        policy.optimizer.zero_grad()
        for (_, p), g in zip(actor + critic, ga + gc):
            p.grad = g.clone()
        for p, g in zip(ref_actor + ref_critic, ga + gc):
            p.grad = g.clone()
        th.nn.utils.clip_grad_norm_(ref_actor, CLIP_NORM)  # the actor only
        before = [p.detach().clone() for _, p in actor + critic]
        policy.optimizer.step()
        ref_opt.step()
        for (name, p), ref in zip(actor + critic, ref_actor + ref_critic):
            th.testing.assert_close(p.detach(), ref.detach(), rtol=1e-5, atol=1e-9, msg=name)
        if optimizer == "sgd":
            # By hand: SGD moves by lr * g, with the actor's g scaled to norm min(norm, 40).
            moved_actor = math.sqrt(sum(float(((p.detach() - b) ** 2).sum()) for (_, p), b in zip(actor, before)))
            moved_critic = math.sqrt(
                sum(float(((p.detach() - b) ** 2).sum()) for (_, p), b in zip(critic, before[len(actor):]))
            )
            assert moved_actor == pytest.approx(ACTOR_LR * min(norm, CLIP_NORM), rel=1e-4)
            assert moved_critic == pytest.approx(CRITIC_LR * norm, rel=1e-4)
    stats = policy.optimizer.pop_grad_norm_stats()
    assert set(stats) == {"actor"}  # the critic is never clipped, so not measured either
    assert stats["actor"]["mean_norm"] == pytest.approx(55.0, rel=1e-4)  # (100 + 10) / 2
    assert stats["actor"]["clip_fraction"] == 0.5 and stats["actor"]["steps"] == 2
    assert policy.optimizer.pop_grad_norm_stats() == {}


def test_clip_norm_is_configurable_saved_and_kept_over_a_checkpoint(tmp_path):
    model = make_model(actor_max_grad_norm=2.5, critic_max_grad_norm=7.0)
    groups = {g["name"]: g["max_grad_norm"] for g in model.policy.optimizer.param_groups}
    assert groups == {"actor": 2.5, "critic": 7.0}
    model.learn(total_timesteps=64)
    stats = model.policy.optimizer.pop_grad_norm_stats()
    assert set(stats) == {"actor", "critic"} and stats["actor"]["steps"] == 1
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    assert (loaded.policy.actor_max_grad_norm, loaded.policy.critic_max_grad_norm) == (2.5, 7.0)
    # A policy built with other limits keeps its own when it loads the optimizer state.
    other = make_model(actor_max_grad_norm=None)
    other.policy.optimizer.load_state_dict(model.policy.optimizer.state_dict())
    assert [g["max_grad_norm"] for g in other.policy.optimizer.param_groups] == [None, None]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(actor_max_grad_norm=0.0), "actor_max_grad_norm"),
        (dict(critic_max_grad_norm=float("inf")), "critic_max_grad_norm"),
        (dict(optimizer_class=type("NoClip", (LRScaleMixin, th.optim.Adam), {})), "max_grad_norm"),
    ],
)
def test_bad_clip_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_model(eps=None, **kwargs)
