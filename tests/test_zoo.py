"""``zoo_configs/ppo.yml``: the paper's Table 2 values, and a real 256-step run through RL Zoo's CLI.

The expected numbers are the paper's (supplement Table 2), written out here by hand.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rfc_gym.sb3.train import find_config, load_hyperparams

ENV_IDS = ("RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0", "RFCHumanoid-NoResidual-v0")
REGULARIZER = "rfc_gym.wrappers.residual_regularizer.ResidualRegularizer"
REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "zoo_configs" / "ppo.yml"


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_yaml_has_the_paper_hyperparameters(env_id: str):
    entry = yaml.safe_load(CONFIG.read_text())[env_id]
    assert entry["gamma"] == 0.95 and entry["gae_lambda"] == 0.95
    assert entry["n_envs"] * entry["n_steps"] == 50_000  # samples per iteration
    assert entry["batch_size"] == 2048 and entry["n_epochs"] == 10 and entry["clip_range"] == 0.2
    assert float(entry["n_timesteps"]) == 2000 * 50_000  # 2000 iterations
    assert isinstance(entry["learning_rate"], float) and entry["learning_rate"] == 5e-5
    assert entry["policy"] == "rfc_gym.sb3.policy.RFCPolicy"
    # critic lr 3e-4 / actor lr 5e-5; the original clipped only the actor's gradient norm, at 40
    assert eval(entry["policy_kwargs"]) == {"value_lr_ratio": 6.0, "actor_max_grad_norm": 40.0}
    assert entry["max_grad_norm"] >= 1e9  # SB3's joint actor+critic clip never binds
    assert eval(entry["normalize"]) == {"norm_obs": True, "norm_reward": False}
    assert entry["env_wrapper"] == (None if env_id.endswith("NoResidual-v0") else REGULARIZER)


def test_rfc_gym_train_reads_the_same_file():
    assert find_config().resolve() == CONFIG.resolve()
    hp = load_hyperparams("RFCHumanoid-Explicit-v0", overrides={"n_envs": 4, "n_steps": 100})
    assert (hp.n_envs, hp.ppo_kwargs["n_steps"], hp.samples_per_iteration) == (4, 100, 400)
    assert hp.ppo_kwargs["learning_rate"] == 5e-5 and hp.ppo_kwargs["gamma"] == 0.95
    assert hp.ppo_kwargs["policy_kwargs"] == {"value_lr_ratio": 6.0, "actor_max_grad_norm": 40.0}
    assert hp.ppo_kwargs["max_grad_norm"] == 1e10
    assert hp.normalize_kwargs == {"norm_obs": True, "norm_reward": False, "gamma": 0.95}
    assert hp.wrappers == [(REGULARIZER, {})]
    # Explicit: five residual bodies at x1000, 100 N of noise at the root and 10 N on the hands
    # and feet (100 N on them fells the body); every entry damps the joints with kd = 0.1 kp and
    # gives them the reference's inverse-dynamics torques (feedforward).
    assert hp.env_kwargs == {"residual_scale": 1000, "residual_bound": 1, "kd_ratio": 0.1, "feedforward": True,
                             "residual_bodies": ["root", "lfoot", "rfoot", "lwrist", "rwrist"]}
    assert hp.recipe_callbacks == [("rfc_gym.sb3.exploration.ResidualStdSchedule", {
        "start_std": 0.01, "end_std": 0.01, "anneal_start": 0, "anneal_end": 0,
        "bodies": ["lfoot", "rfoot", "lwrist", "rwrist"]})]
    # Implicit: x1000 in a +-1 Box under the fixed std 0.1 (100 N of residual noise) until 0.5 M
    # samples, then the mean-residual penalty (weight 0.3, torque at 0.033 of it) and the noise
    # down to 30 N by 1.5 M; kd = 0.1 kp, feedforward. Preset ff is the eleventh session's (no penalty, no
    # schedule); scale1000 the seventh's: the paper's kd = 0.2 kp (the env default), no feedforward.
    implicit = load_hyperparams("RFCHumanoid-Implicit-v0")
    assert implicit.env_kwargs == {"residual_scale": 1000, "residual_bound": 1, "kd_ratio": 0.1, "feedforward": True}
    assert implicit.recipe_callbacks == [
        ("rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty",
         {"weight": 0.3, "start": 500_000, "ramp_end": 1_500_000, "torque_weight": 0.033}),
        ("rfc_gym.sb3.exploration.ResidualStdSchedule",
         {"start_std": 0.1, "end_std": 0.03, "anneal_start": 500_000, "anneal_end": 1_500_000}),
    ]
    # Preset after_completion (the backflip's): no penalty and 100 N of noise until the run's first
    # evaluation that completes the clip, then the penalty on the mean residual's length (w 0.4,
    # torque at 0.1 of it) ramped in over 0.1 M samples and the noise down to 30 N over 0.25 M.
    landing = load_hyperparams("RFCHumanoid-Implicit-v0", preset="after_completion")
    assert landing.env_kwargs == implicit.env_kwargs and landing.ppo_kwargs == implicit.ppo_kwargs
    assert landing.recipe_callbacks == [
        ("rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty",
         {"weight": 0.4, "start": 0, "ramp_end": 100_000, "torque_weight": 0.1, "form": "magnitude", "after": "completes"}),
        ("rfc_gym.sb3.exploration.ResidualStdSchedule",
         {"start_std": 0.1, "end_std": 0.03, "anneal_start": 0, "anneal_end": 250_000, "after": "completes"}),
    ]
    ff = load_hyperparams("RFCHumanoid-Implicit-v0", preset="ff")
    assert ff.env_kwargs == implicit.env_kwargs and ff.recipe_callbacks == []
    assert ff.ppo_kwargs == implicit.ppo_kwargs and ff.wrappers == implicit.wrappers
    scale1000 = load_hyperparams("RFCHumanoid-Implicit-v0", preset="scale1000")
    assert scale1000.env_kwargs == {"residual_scale": 1000, "residual_bound": 1} and scale1000.recipe_callbacks == []
    assert scale1000.ppo_kwargs == implicit.ppo_kwargs and scale1000.wrappers == implicit.wrappers
    anneal = load_hyperparams("RFCHumanoid-Implicit-v0", preset="anneal")
    assert anneal.env_kwargs == {} and anneal.recipe_callbacks == [
        ("rfc_gym.sb3.exploration.ResidualStdSchedule", {"start_std": 1.0, "end_std": 0.1, "anneal_start": 1_000_000, "anneal_end": 3_000_000})
    ]
    no_residual = load_hyperparams("RFCHumanoid-NoResidual-v0")
    assert no_residual.wrappers == [] and no_residual.recipe_callbacks == [] and no_residual.env_kwargs == {"kd_ratio": 0.1, "feedforward": True}
    with pytest.raises(ValueError, match="only sizes"):
        load_hyperparams("RFCHumanoid-Explicit-v0", overrides={"gamma": 1})
    with pytest.raises(ValueError, match="no entry"):
        load_hyperparams("Humanoid-v5")


def _zoo_train(tmp_path: Path, config: Path, env_kwargs: list[str]) -> Path:
    """256 samples of RL Zoo's CLI on ``config``; returns the run folder."""
    env_id = "RFCHumanoid-Implicit-v0"
    cmd = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", env_id, "--gym-packages", "rfc_gym",
        "-conf", str(config), "--env-kwargs", *env_kwargs, "-n", "256",
        "--hyperparams", "n_steps:128", "batch_size:64", "n_envs:1",
        "-f", str(tmp_path), "--eval-freq", "-1", "--seed", "0", "--n-eval-envs", "1",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return tmp_path / "ppo" / f"{env_id}_1"


def test_rl_zoo_cli_trains_with_our_yaml(tmp_path: Path, cmu_env):
    pytest.importorskip("rl_zoo3")
    env_id = "RFCHumanoid-Implicit-v0"
    # RL Zoo's --env-kwargs replaces the entry's env_kwargs, so the x1000 unit, kd and feedforward
    # are given with the clip.
    run = _zoo_train(tmp_path, CONFIG, ["clip:'cartwheel'", "residual_scale:1000", "residual_bound:1", "kd_ratio:0.1",
                                        "feedforward:True"])
    model_path = run / f"{env_id}.zip"
    assert model_path.is_file()

    from stable_baselines3 import PPO

    model = PPO.load(model_path, device="cpu")
    assert model.num_timesteps == 256  # 2 iterations of 128
    assert type(model.policy).__name__ == "RFCPolicy"
    assert model.policy.value_lr_ratio == pytest.approx(6.0)
    assert model.policy.log_std.exp().detach().numpy() == pytest.approx(0.1)  # no schedule: 100 N at x1000
    assert model.action_space.high[-6:] == pytest.approx(1.0)  # the +-1 Box of residual_bound 1
    assert (model.gamma, model.gae_lambda, model.n_epochs, model.batch_size) == (0.95, 0.95, 10, 64)
    assert model.lr_schedule(1.0) == pytest.approx(5e-5) and model.lr_schedule(0.5) == pytest.approx(5e-5)
    with open(run / env_id / "vecnormalize.pkl", "rb") as fh:
        stats = pickle.load(fh)
    assert stats.norm_obs and not stats.norm_reward
    saved = yaml.load((run / env_id / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(saved)["env_wrapper"] == REGULARIZER
    assert dict(saved)["env_kwargs"] == {"clip": "cartwheel", "residual_scale": 1000, "residual_bound": 1, "kd_ratio": 0.1,
                                         "feedforward": True}


def test_rl_zoo_trains_a_preset_from_a_file_of_its_own(tmp_path: Path, cmu_env):
    """The `anneal` preset copied under the env id (RL Zoo reads only that entry): RL Zoo builds
    its ResidualStdSchedule, so the 6 wrench dims explore at 1.0 for the first 1 M samples and
    the joints at the paper's 0.1."""
    pytest.importorskip("rl_zoo3")
    entry = yaml.safe_load(CONFIG.read_text())["RFCHumanoid-Implicit-v0-anneal"]
    config = tmp_path / "anneal.yml"
    config.write_text(yaml.safe_dump({"RFCHumanoid-Implicit-v0": entry}))
    run = _zoo_train(tmp_path, config, ["clip:'cartwheel'"])

    from stable_baselines3 import PPO

    model = PPO.load(run / "RFCHumanoid-Implicit-v0.zip", device="cpu")
    std = model.policy.log_std.exp().detach().numpy()
    assert std[:-6] == pytest.approx(0.1) and std[-6:] == pytest.approx(1.0)
    assert model.action_space.high[-6:] == pytest.approx(10.0)  # the env's x100 unit in its +-10 Box


def test_rl_zoo_trains_the_after_completion_preset(tmp_path: Path, cmu_env):
    """The backflip's preset under RL Zoo, which builds each callback of the entry on its own:
    its schedules, anchored on the run's first completion, find the entry's
    ImitationEvalCallback (without it they refuse to start, and RL Zoo exits non-zero), and
    since 256 samples never complete the clip the residual keeps its 100 N of noise."""
    pytest.importorskip("rl_zoo3")
    entry = yaml.safe_load(CONFIG.read_text())["RFCHumanoid-Implicit-v0-after_completion"]
    evaluation = "rfc_gym.sb3.eval_callback.ImitationEvalCallback"
    assert list(entry["callback"][0]) == [evaluation]  # first, so it evaluates before they read it
    entry["callback"][0] = {evaluation: {"every": 1, "log_dir": str(tmp_path / "evals")}}
    config = tmp_path / "after_completion.yml"
    config.write_text(yaml.safe_dump({"RFCHumanoid-Implicit-v0": entry}))
    run = _zoo_train(tmp_path, config, ["clip:'backflip'", "residual_scale:1000", "residual_bound:1", "kd_ratio:0.1",
                                        "feedforward:True"])

    from stable_baselines3 import PPO

    model = PPO.load(run / "RFCHumanoid-Implicit-v0.zip", device="cpu")
    assert model.num_timesteps == 256
    assert model.policy.log_std.exp().detach().numpy() == pytest.approx(0.1)
    records = [json.loads(line) for line in (tmp_path / "evals" / "evaluations.jsonl").read_text().splitlines()]
    assert [r["samples"] for r in records] == [0, 128, 256] and not any(r["targets_met"]["completes"] for r in records)


def test_synthesis_ids_fall_back_to_the_entry_of_their_rfc_id():
    # Implicit synthesis has its own entry (3000 iterations); Explicit / NoResidual synthesis use
    # the RFC id with the same residual mode, so NoResidual keeps "no regulariser".
    own = load_hyperparams("RFCHumanoidSynthesis-Implicit-v0")
    assert own.entry == "RFCHumanoidSynthesis-Implicit-v0" and own.n_timesteps == 3000 * 50_000
    explicit = load_hyperparams("RFCHumanoidSynthesis-Explicit-v0")
    assert explicit.entry == "RFCHumanoid-Explicit-v0" and explicit.wrappers == [(REGULARIZER, {})]
    none = load_hyperparams("RFCHumanoidSynthesis-NoResidual-v0")
    assert none.entry == "RFCHumanoid-NoResidual-v0" and none.wrappers == []
    assert none.n_timesteps == 2000 * 50_000 and none.ppo_kwargs["batch_size"] == 2048


def test_find_config_falls_back_to_the_installed_copy(tmp_path: Path, monkeypatch):
    import rfc_gym.sb3.train as train_mod

    monkeypatch.delenv(train_mod.CONFIG_ENV, raising=False)
    monkeypatch.setattr(train_mod, "_REPO_CONFIG", tmp_path / "no_checkout" / "zoo_configs" / "ppo.yml")
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "prefix"))
    with pytest.raises(FileNotFoundError, match="--config"):
        find_config()
    installed = tmp_path / "prefix" / "share" / "rfc_gym" / "ppo.yml"
    installed.parent.mkdir(parents=True)
    installed.write_text(CONFIG.read_text())
    assert find_config() == installed
    assert load_hyperparams("RFCHumanoid-Implicit-v0").ppo_kwargs["gamma"] == 0.95


def test_setup_cfg_installs_the_yaml_where_find_config_looks():
    import configparser

    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    files = cfg["options.data_files"]["share/rfc_gym"].split()
    assert files == ["zoo_configs/ppo.yml"]
