"""Recipe presets: a second YAML entry ``<ENV_ID>-<PRESET>`` selected by ``rfc-gym train --preset``,
its ``env_kwargs`` reaching the env and the manifest, and ``rfc-gym eval`` rebuilding that env.

The YAML here is a temporary file written by the test (the real fast recipe is measured by the
lead); tiny real runs (2 envs × 16 steps).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from rfc_gym.sb3.checkpoint import CheckpointError, read_checkpoint  # noqa: E402
from rfc_gym.sb3.evaluate import load_policy  # noqa: E402
from rfc_gym.sb3.train import (  # noqa: E402
    TrainConfig,
    default_preset,
    find_config,
    load_hyperparams,
    presets_of,
    train,
)

ENV_ID = "RFCHumanoid-Implicit-v0"
CLIP = "cartwheel"
N_ENVS, N_STEPS, BATCH = 2, 16, 32
PER_ITER = N_ENVS * N_STEPS
FAST_LR = 1.0e-4
FAST_SCALE = 432.0  # a residual range no default has
FAST_MARGIN = 0.25


@pytest.fixture()
def config(tmp_path: Path) -> Path:
    """The project's YAML plus a "fast" entry for the Implicit id."""
    table = yaml.safe_load(find_config().read_text())
    table[f"{ENV_ID}-fast"] = {
        **table[ENV_ID],
        "learning_rate": FAST_LR,
        "n_epochs": 2,
        "env_kwargs": {"residual_scale": FAST_SCALE, "termination_margin": FAST_MARGIN},
    }
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump(table))
    return path


def tiny(out: Path, config: Path, **kw) -> TrainConfig:
    base = dict(
        env_id=ENV_ID, clip=CLIP, out_dir=out, n_envs=N_ENVS, n_steps=N_STEPS, batch_size=BATCH,
        checkpoint_every=1, progress_bar=False, tensorboard=False, verbose=0, threads=1, update_threads=1,
        config=config, eval_every=0,
    )
    base.update(kw)
    return TrainConfig(**base)


class SeeEnv(BaseCallback):
    """Records what the training env was built with (sub-env 0's simulation options)."""

    def _on_training_start(self) -> None:
        sim = self.training_env.get_attr("sim", indices=[0])[0]
        self.residual_scale = float(sim.options.residual_scale)

    def _on_step(self) -> bool:
        return True


def test_load_hyperparams_picks_the_preset_entry(config: Path):
    # The project's own presets (after_completion, anneal, backflip, ff, scale1000) and the test's.
    assert presets_of(ENV_ID, yaml.safe_load(config.read_text())) == [
        "after_completion", "anneal", "backflip", "fast", "ff", "scale1000"]
    hp = load_hyperparams(ENV_ID, config, preset="fast")
    assert hp.entry == f"{ENV_ID}-fast" and hp.preset == "fast"
    assert hp.ppo_kwargs["learning_rate"] == FAST_LR and hp.ppo_kwargs["n_epochs"] == 2
    assert hp.env_kwargs == {"residual_scale": FAST_SCALE, "termination_margin": FAST_MARGIN}
    paper = load_hyperparams(ENV_ID, config)
    assert paper.entry == ENV_ID and paper.ppo_kwargs["learning_rate"] == 5e-5
    assert paper.env_kwargs == {"residual_scale": 1000, "residual_bound": 1, "kd_ratio": 0.1, "feedforward": True}
    with pytest.raises(ValueError, match="presets of RFCHumanoid-Implicit-v0: after_completion, anneal, backflip, fast, ff, scale1000"):
        load_hyperparams(ENV_ID, config, preset="turbo")
    with pytest.raises(ValueError, match="presets of RFCHumanoid-Explicit-v0: none"):
        load_hyperparams("RFCHumanoid-Explicit-v0", config, preset="fast")
    with pytest.raises(ValueError, match="letters, digits"):
        load_hyperparams(ENV_ID, config, preset="fa st")


@pytest.mark.parametrize("vec_env", ["fast", "dummy"])
def test_preset_env_kwargs_reach_the_env_manifest_and_eval(tmp_path: Path, config: Path, cmu_env, vec_env: str):
    seen = SeeEnv()
    out = tmp_path / "run"
    result = train(tiny(out, config, preset="fast", timesteps=PER_ITER, vec_env=vec_env, extra_callbacks=[seen]))
    assert seen.residual_scale == FAST_SCALE
    assert result.model.learning_rate == FAST_LR and result.model.n_epochs == 2
    m = read_checkpoint(out).manifest
    assert (m["preset"], m["hyperparams_entry"]) == ("fast", f"{ENV_ID}-fast")
    assert m["env_kwargs"] == {"residual_scale": FAST_SCALE, "termination_margin": FAST_MARGIN, "clip": CLIP}
    # rfc-gym eval's loader rebuilds the same env from the manifest.
    policy = load_policy(out)
    env = gym.make(policy.env_id, **{**policy.env_kwargs, "clip": CLIP})
    assert env.unwrapped.sim.options.residual_scale == FAST_SCALE
    env.close()


def test_resume_keeps_the_runs_preset(tmp_path: Path, config: Path, cmu_env):
    out = tmp_path / "run"
    train(tiny(out, config, preset="fast", timesteps=PER_ITER, vec_env="dummy"))
    with pytest.raises(CheckpointError, match="preset 'fast'"):
        train(tiny(out, config, preset="other", resume=True, timesteps=2 * PER_ITER, vec_env="dummy"))
    seen = SeeEnv()
    result = train(tiny(out, config, resume=True, timesteps=2 * PER_ITER, vec_env="dummy", extra_callbacks=[seen]))
    assert seen.residual_scale == FAST_SCALE and result.checkpoint.num_timesteps == 2 * PER_ITER
    assert result.checkpoint.manifest["preset"] == "fast"
    # The CLI's --env-kwarg still wins over the entry's, and a changed value is refused on resume.
    with pytest.raises(CheckpointError, match="env_kwargs"):
        train(tiny(out, config, resume=True, timesteps=3 * PER_ITER, vec_env="dummy",
                   env_kwargs={"residual_scale": 100.0}))


def test_cli_preset_flag(tmp_path: Path, config: Path, cmu_env, capsys):
    from rfc_gym.cli import train_cmd

    parser = argparse.ArgumentParser(prog="rfc-gym")
    train_cmd.register(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "cli"
    args = parser.parse_args([
        "train", "--env", ENV_ID, "--clip", CLIP, "--out", str(out), "--config", str(config), "--preset", "fast",
        "--timesteps", str(PER_ITER), "--n-envs", str(N_ENVS), "--n-steps", str(N_STEPS), "--batch-size", str(BATCH),
        "--eval-every", "1", "--eval-targets", "backflip", "--no-progress", "--quiet",
    ])
    assert args.func(args) == 0
    m = read_checkpoint(out).manifest
    assert m["preset"] == "fast" and m["env_kwargs"]["residual_scale"] == FAST_SCALE
    assert m["evaluation"]["targets"]["root_relative_mm"] == 71.0 and m["evaluation"]["evaluations"] == 2


def test_the_backflip_trains_with_its_own_entry_by_default():
    """The project's YAML: the backflip's own entry is preset after_completion's recipe at twice
    the penalty's weight (0.8), and a new run of the Implicit env on the backflip picks it without
    --preset; other clips, the other residual modes and --preset none get the env's entry."""
    assert default_preset(ENV_ID, "backflip", None) == "backflip"
    assert default_preset(ENV_ID, "backflip", "none") is None
    assert default_preset(ENV_ID, "backflip", "ff") == "ff"
    assert default_preset(ENV_ID, "cartwheel", None) is None
    assert default_preset("RFCHumanoid-NoResidual-v0", "backflip", None) is None
    own, named = load_hyperparams(ENV_ID, preset="backflip"), load_hyperparams(ENV_ID, preset="after_completion")
    assert own.ppo_kwargs == named.ppo_kwargs and own.env_kwargs == named.env_kwargs
    assert [name.rsplit(".", 1)[1] for name, _ in own.recipe_callbacks] == ["ResidualMeanPenalty", "ResidualStdSchedule"]
    assert all(kwargs["after"] == "completes" for _, kwargs in own.recipe_callbacks)
    (_, own_penalty), (schedule, own_schedule) = own.recipe_callbacks
    (_, named_penalty), named_schedule = named.recipe_callbacks
    assert own_penalty == {**named_penalty, "weight": 0.8} and named_penalty["weight"] == 0.4
    assert (schedule, own_schedule) == named_schedule


@pytest.fixture()
def clip_config(config: Path) -> Path:
    """config plus an entry of the cartwheel's own, with a residual range no other entry has."""
    table = yaml.safe_load(config.read_text())
    table[f"{ENV_ID}-{CLIP}"] = {**table[ENV_ID], "env_kwargs": {"residual_scale": 2 * FAST_SCALE}}
    config.write_text(yaml.safe_dump(table))
    return config


def test_a_clip_with_an_entry_of_its_own_trains_with_it_unless_told_none(tmp_path: Path, clip_config: Path, cmu_env):
    seen = SeeEnv()
    own = tmp_path / "own"
    train(tiny(own, clip_config, timesteps=PER_ITER, vec_env="dummy", extra_callbacks=[seen]))
    m = read_checkpoint(own).manifest
    assert seen.residual_scale == 2 * FAST_SCALE
    assert (m["preset"], m["hyperparams_entry"]) == (CLIP, f"{ENV_ID}-{CLIP}")
    # --resume keeps it without --preset, and refuses to switch to the env's entry.
    assert train(tiny(own, clip_config, resume=True, timesteps=2 * PER_ITER, vec_env="dummy")).checkpoint.manifest["preset"] == CLIP
    with pytest.raises(CheckpointError, match="preset 'cartwheel'; --resume cannot switch it to 'none'"):
        train(tiny(own, clip_config, preset="none", resume=True, timesteps=3 * PER_ITER, vec_env="dummy"))
    seen = SeeEnv()
    plain = tmp_path / "plain"
    train(tiny(plain, clip_config, preset="none", timesteps=PER_ITER, vec_env="dummy", extra_callbacks=[seen]))
    m = read_checkpoint(plain).manifest
    assert seen.residual_scale == 1000.0 and (m["preset"], m["hyperparams_entry"]) == (None, ENV_ID)
    # A resumed plain run accepts --preset none as what it is.
    assert train(tiny(plain, clip_config, preset="none", resume=True, timesteps=2 * PER_ITER,
                      vec_env="dummy")).checkpoint.num_timesteps == 2 * PER_ITER
