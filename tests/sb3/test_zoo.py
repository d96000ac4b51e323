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

from rfc_gym.sb3.recipe import find_config, load_hyperparams

pytestmark = pytest.mark.slow  # RL Zoo's CLI in subprocesses

ENV_IDS = ("RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0", "RFCHumanoid-NoResidual-v0")
REGULARIZER = "rfc_gym.wrappers.residual_regularizer.ResidualRegularizer"
#: The callback that keeps RL Zoo's best model's own observation statistics.
BEST_STATS = "rfc_gym.sb3.zoo_best_model.ZooBestModelStatistics"
REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "zoo_configs" / "ppo.yml"


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_yaml_has_the_paper_hyperparameters(env_id: str):
    entry = yaml.safe_load(CONFIG.read_text())[env_id]
    assert entry["gamma"] == 0.95 and entry["gae_lambda"] == 0.95
    assert entry["n_envs"] * entry["n_steps"] == 50_000  # samples per iteration
    assert entry["batch_size"] == 2048 and entry["n_epochs"] == 10 and entry["clip_range"] == 0.2
    assert float(entry["n_timesteps"]) == 100 * 50_000  # 100 iterations: the 5 M samples a clip gets
    assert isinstance(entry["learning_rate"], float) and entry["learning_rate"] == 5e-5
    assert entry["policy"] == "rfc_gym.sb3.policy.RFCPolicy"
    # critic lr 3e-4 / actor lr 5e-5; the original clipped only the actor's gradient norm, at 40
    assert eval(entry["policy_kwargs"]) == {"value_lr_ratio": 6.0, "actor_max_grad_norm": 40.0}
    assert entry["max_grad_norm"] >= 1e9  # SB3's joint actor+critic clip never binds
    assert eval(entry["normalize"]) == {"norm_obs": True, "norm_reward": False}
    assert entry["env_wrapper"] == (None if env_id.endswith("NoResidual-v0") else REGULARIZER)


def test_every_normalising_entry_keeps_the_best_models_statistics():
    for env_id in yaml.safe_load(CONFIG.read_text()):
        hp = load_hyperparams(env_id)
        if hp.normalize_kwargs and hp.normalize_kwargs.get("norm_obs", True):
            assert BEST_STATS in [name for name, _ in hp.callbacks], env_id


def _best_model_run(tmp_path: Path, monkeypatch, scores: list[float]) -> tuple[Path, Path]:
    """SB3 PPO on CartPole with RL Zoo's evaluation (EvalCallback with SaveVecNormalizeCallback,
    after the YAML's callbacks, as ExperimentManager builds it) every 16 steps, whose mean rewards
    are ``scores``; then RL Zoo's final save of the statistics. Returns (best_model.zip, its statistics)."""
    import gymnasium as gym
    from rl_zoo3.callbacks import SaveVecNormalizeCallback
    from stable_baselines3 import PPO
    from stable_baselines3.common import callbacks as sb3_callbacks
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from rfc_gym.sb3.zoo_best_model import ZooBestModelStatistics

    rewards = iter(scores)
    monkeypatch.setattr(sb3_callbacks, "evaluate_policy", lambda *a, **k: ([next(rewards)], [1]))

    def make() -> VecNormalize:
        return VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]), norm_reward=False)

    params = tmp_path / "CartPole-v1"
    evaluation = sb3_callbacks.EvalCallback(
        make(), eval_freq=16, n_eval_episodes=1, best_model_save_path=str(tmp_path), verbose=0,
        callback_on_new_best=SaveVecNormalizeCallback(save_freq=1, save_path=str(params)))
    model = PPO("MlpPolicy", make(), n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(16 * len(scores), callback=[ZooBestModelStatistics(), evaluation])
    model.get_vec_normalize_env().save(str(params / "vecnormalize.pkl"))  # save_trained_model
    return tmp_path / "best_model.zip", tmp_path / "best_model_vecnormalize.pkl"


@pytest.mark.parametrize("scores, best_step", [([1.0, 3.0, 2.0], 32), ([1.0, 2.0, 3.0], 48)], ids=["middle", "last"])
def test_the_best_models_statistics_are_of_its_moment(tmp_path: Path, monkeypatch, scores, best_step):
    # A best in the middle is copied at the next step; one at the last step when training ends.
    pytest.importorskip("rl_zoo3")
    from rfc_gym.sb3.loading import load_vec_normalize, model_num_timesteps

    best, stats = _best_model_run(tmp_path, monkeypatch, scores)
    assert model_num_timesteps(best) == best_step
    assert round(float(load_vec_normalize(stats).ret_rms.count)) == best_step
    assert round(float(load_vec_normalize(tmp_path / "CartPole-v1" / "vecnormalize.pkl").ret_rms.count)) == 48


def test_the_callback_does_nothing_without_rl_zoos_evaluation(caplog, capsys):
    import logging

    from stable_baselines3 import PPO

    from rfc_gym.sb3.zoo_best_model import ZooBestModelStatistics

    caplog.set_level(logging.DEBUG, logger="rfc_gym.sb3.zoo_best_model")
    model = PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, n_epochs=1, device="cpu")
    model.learn(32, callback=ZooBestModelStatistics())  # as under rfc-gym train: no RL Zoo EvalCallback
    assert [r.levelno for r in caplog.records] == [logging.DEBUG]
    assert capsys.readouterr().out == ""


def test_rfc_gym_train_reads_the_same_file():
    assert find_config().resolve() == CONFIG.resolve()
    hp = load_hyperparams("RFCHumanoid-Explicit-v0", overrides={"n_envs": 4, "n_steps": 100})
    assert (hp.n_envs, hp.ppo_kwargs["n_steps"], hp.samples_per_iteration) == (4, 100, 400)
    assert hp.ppo_kwargs["learning_rate"] == 5e-5 and hp.ppo_kwargs["gamma"] == 0.95
    assert hp.ppo_kwargs["policy_kwargs"] == {"value_lr_ratio": 6.0, "actor_max_grad_norm": 40.0}
    assert hp.ppo_kwargs["max_grad_norm"] == 1e10
    assert hp.normalize_kwargs == {"norm_obs": True, "norm_reward": False, "gamma": 0.95}
    assert hp.wrappers == [(REGULARIZER, {})]
    # The registered defaults are the recipe's settings, so no entry repeats env kwargs.
    assert hp.env_kwargs == {}
    # Explicit: 100 N of noise at the root and 10 N on the hands and feet (100 N on them fells the body).
    assert hp.callback_kwargs("rfc_gym.sb3.schedules.ResidualStdSchedule") == {
        "start_std": 0.01, "end_std": 0.01, "bodies": ["lfoot", "rfoot", "lwrist", "rwrist"]}
    # Implicit: the residual budget acts on the evaluation of every iteration, as its child.
    implicit = load_hyperparams("RFCHumanoid-Implicit-v0")
    assert implicit.env_kwargs == {}
    assert implicit.callback_kwargs("rfc_gym.sb3.eval_callback.ImitationEvalCallback") == {
        "every": 1, "callback_after_eval": {"rfc_gym.sb3.residual_budget.ResidualBudget": {"force_n": 10, "torque_nm": 45}}}
    no_residual = load_hyperparams("RFCHumanoid-NoResidual-v0")
    assert no_residual.wrappers == [] and no_residual.env_kwargs == {}
    assert [name for name, _ in no_residual.callbacks] == [
        "rfc_gym.sb3.callbacks.RFCTensorboardCallback", "rfc_gym.sb3.eval_callback.ImitationEvalCallback", BEST_STATS]
    with pytest.raises(ValueError, match="only sizes"):
        load_hyperparams("RFCHumanoid-Explicit-v0", overrides={"gamma": 1})
    with pytest.raises(ValueError, match="unknown env id 'Humanoid-v5'"):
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
    # The registered defaults are the recipe's, so the clip is all RL Zoo needs. (The project's entry,
    # with the evaluation's records sent to a folder of the test's: SB3's own is a temporary one.)
    table = yaml.safe_load(CONFIG.read_text())
    entry = table[env_id]
    entry["callback"][0]["rfc_gym.sb3.eval_callback.ImitationEvalCallback"]["log_dir"] = str(tmp_path / "evals")
    config = tmp_path / "ppo.yml"
    config.write_text(yaml.safe_dump({env_id: entry}))
    run = _zoo_train(tmp_path, config, ["clip:'cartwheel'"])
    model_path = run / f"{env_id}.zip"
    assert model_path.is_file()

    from stable_baselines3 import PPO

    model = PPO.load(model_path, device="cpu")
    assert model.num_timesteps == 256  # 2 iterations of 128
    assert type(model.policy).__name__ == "RFCPolicy"
    assert model.policy.value_lr_ratio == pytest.approx(6.0)
    assert model.policy.log_std.exp().detach().numpy() == pytest.approx(0.1)  # 100 N at x1000 until a completion
    assert model.action_space.high[-6:] == pytest.approx(1.0)  # the +-1 Box of residual_bound 1
    assert (model.gamma, model.gae_lambda, model.n_epochs, model.batch_size) == (0.95, 0.95, 10, 64)
    assert model.lr_schedule(1.0) == pytest.approx(5e-5) and model.lr_schedule(0.5) == pytest.approx(5e-5)
    with open(run / env_id / "vecnormalize.pkl", "rb") as fh:
        stats = pickle.load(fh)
    assert stats.norm_obs and not stats.norm_reward
    saved = yaml.load((run / env_id / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(saved)["env_wrapper"] == REGULARIZER
    assert "env_kwargs" not in dict(saved)  # the entry gives none: the registered defaults
    # RL Zoo built the entry's evaluation with the budget as its child: one record per iteration,
    # each with the budget's state, which leaves level 0 at the run's first completion.
    records = [json.loads(line) for line in (tmp_path / "evals" / "evaluations.jsonl").read_text().splitlines()]
    assert [r["samples"] for r in records] == [0, 128, 256]
    for k, r in enumerate(records):
        completed = any(q["targets_met"]["completes"] for q in records[:k + 1])
        assert (r["residual_budget"]["best_level"] >= 1) == completed


def test_synthesis_ids_fall_back_to_the_entry_of_their_rfc_id(tmp_path: Path):
    # Every registered id has its entry in the project's file; a file without the synthesis
    # entries trains them with the RFC id of the same residual mode (the right regulariser or none).
    table = yaml.safe_load(CONFIG.read_text())
    assert load_hyperparams("RFCHumanoidSynthesis-Implicit-v0").n_timesteps == 400 * 50_000
    config = tmp_path / "ppo.yml"
    config.write_text(yaml.safe_dump({k: v for k, v in table.items() if not k.startswith("RFCHumanoidSynthesis")}))
    explicit = load_hyperparams("RFCHumanoidSynthesis-Explicit-v0", config)
    assert explicit.entry == "RFCHumanoid-Explicit-v0" and explicit.wrappers == [(REGULARIZER, {})]
    none = load_hyperparams("RFCHumanoidSynthesis-NoResidual-v0", config)
    assert none.entry == "RFCHumanoid-NoResidual-v0" and none.wrappers == []


def test_find_config_falls_back_to_the_installed_copy(tmp_path: Path, monkeypatch):
    import rfc_gym.sb3.recipe as recipe_mod

    monkeypatch.delenv(recipe_mod.CONFIG_ENV, raising=False)
    monkeypatch.setattr(recipe_mod, "_REPO_CONFIG", tmp_path / "no_checkout" / "zoo_configs" / "ppo.yml")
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
