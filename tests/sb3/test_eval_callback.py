"""Periodic imitation evaluation during training (``rfc_gym.sb3.eval_callback``).

Tiny real PPO runs on the cartwheel (2 envs × 16 steps = 32 samples per iteration). The logged
numbers are checked against ``rfc-gym eval``'s own evaluation of the saved checkpoint (an
independent load from disk), the TensorBoard event files are read back with TensorBoard's own
reader, and the target logic is checked on hand-made metric dicts. Nothing here depends on the
clip's length or on today's metric values.
"""

from __future__ import annotations

import json
import math
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from rfc_gym.sb3.checkpoint import read_checkpoint  # noqa: E402
from rfc_gym.sb3.eval_callback import (  # noqa: E402
    CLIP_TARGETS,
    EVALUATIONS_NAME,
    SUMMARY_NAME,
    ImitationEvalCallback,
    ImitationTargets,
    first_crossings,
    parse_targets,
    read_evaluations,
    targets_for_clip,
    targets_met,
)
from rfc_gym.sb3.evaluate import evaluate  # noqa: E402
from rfc_gym.sb3.train import train  # noqa: E402
from conftest import tiny_train_config as tiny  # noqa: E402

ENV_ID = "RFCHumanoid-Implicit-v0"
CLIP = "cartwheel"
N_ENVS, N_STEPS, BATCH = 2, 16, 32
PER_ITER = N_ENVS * N_STEPS




# ------------------------------------------------------------------ targets, by hand


#: The original RFC's numbers on the eight clips (root-relative mm, global mm, force N), written out.
ORIGINAL = {"ballet1": (174, 1052, 15.4), "ballet2": (120, 675, 15.6), "ballet3": (55, 307, 18.2),
            "backflip": (71, 101, 15.4), "cartwheel": (60, 223, 20.6), "jump_kick": (41, 164, 21.3),
            "side_flip": (70, 108, 16.6), "handspring": (50, 90, 23.2)}


def test_targets_are_the_original_s_numbers_by_clip_name():
    for clip, numbers in ORIGINAL.items():
        t = targets_for_clip(clip)
        assert (t.root_relative_mm, t.global_mm, t.residual_force_n) == numbers and t.name == clip
        assert t.needs_success == (not clip.startswith("ballet"))  # the world-reward clips
    assert targets_for_clip("/data/backflip.amc") == CLIP_TARGETS["backflip"]
    # Any other clip: completion and root-relative only, success where it is scored in the world frame.
    other = targets_for_clip("124_03", "world")
    assert (other.name, other.global_mm, other.residual_force_n, other.needs_success) == ("generic", None, None, True)
    assert not targets_for_clip("124_03", "local").needs_success
    assert parse_targets("backflip") == CLIP_TARGETS["backflip"]
    custom = parse_targets("root_relative_mm=50, residual_force_n=none")
    assert (custom.root_relative_mm, custom.global_mm, custom.residual_force_n) == (50.0, None, None)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_targets("mpjpe=3")
    with pytest.raises(ValueError, match="not a number"):
        parse_targets("global_mm=far")
    with pytest.raises(ValueError, match="positive"):
        ImitationTargets(-1.0, None, None)


T = ImitationTargets(60.0, 223.0, 20.6)


def metrics(completed: bool, rr: float, g: float, force: float, success: bool | None = None) -> dict:
    return {"completed": completed, "success": completed if success is None else success,
            "mpjpe_root_relative_mm": rr, "mpjpe_global_mm": g, "residual_force_mean_n": force}


@pytest.mark.parametrize(
    "m, expect",
    [
        # A fall: nothing counts, however small the error over the frames it lasted.
        (metrics(False, 10.0, 10.0, 1.0), dict(completes=False, succeeds=False, root_relative=False, **{"global": False}, residual=False, local=False, must=False, all=False)),
        (metrics(True, 84.0, 541.0, 67.0), dict(completes=True, succeeds=True, root_relative=False, **{"global": False}, residual=False, local=False, must=False, all=False)),
        (metrics(True, 59.0, 268.0, 79.0), dict(completes=True, succeeds=True, root_relative=True, **{"global": False}, residual=False, local=False, must=False, all=False)),
        (metrics(True, 60.0, 223.0, 20.6), dict(completes=True, succeeds=True, root_relative=True, **{"global": True}, residual=True, local=True, must=True, all=True)),
        # Tracks the pose with little help, off the reference's world path: local, not all.
        (metrics(True, 59.0, 900.0, 10.0), dict(completes=True, succeeds=True, root_relative=True, **{"global": False}, residual=True, local=True, must=True, all=False)),
        # Survived to the end without following it (some body > 0.5 m off): completes, no success.
        (metrics(True, 223.0, 444.0, 64.0, success=False),
         dict(completes=True, succeeds=False, root_relative=False, **{"global": False}, residual=False, local=False, must=False, all=False)),
        (metrics(True, 59.0, 200.0, math.nan), dict(completes=True, succeeds=True, root_relative=True, **{"global": True}, residual=False, local=False, must=False, all=False)),
    ],
)
def test_targets_met_by_hand(m: dict, expect: dict):
    assert targets_met(m, T) == expect


def test_must_asks_for_success_where_the_targets_say():
    world = ImitationTargets(60.0, 223.0, 20.6, needs_success=True)
    tracked_off_path = metrics(True, 50.0, 400.0, 10.0, success=False)
    assert targets_met(tracked_off_path, T)["must"] and not targets_met(tracked_off_path, world)["must"]
    assert targets_met(metrics(True, 50.0, 400.0, 10.0), world)["must"]


def test_first_crossings_are_the_first_records_that_met_each_target():
    records = [
        {"samples": 0, "wall_s": 1.0, "iteration": 0, "targets_met": targets_met(metrics(False, 0, 0, 0), T)},
        {"samples": 100, "wall_s": 10.0, "iteration": 2, "targets_met": targets_met(metrics(True, 90, 500, 30), T)},
        {"samples": 150, "wall_s": 15.0, "iteration": 3, "targets_met": targets_met(metrics(False, 10, 10, 1), T)},
        {"samples": 200, "wall_s": 20.0, "iteration": 4, "targets_met": targets_met(metrics(True, 50, 300, 30), T)},
        {"samples": 300, "wall_s": 30.0, "iteration": 6, "targets_met": targets_met(metrics(True, 55, 200, 10), T)},
    ]
    first = first_crossings(records)
    assert first["completes"] == {"samples": 100, "wall_s": 10.0, "iteration": 2}
    assert first["root_relative"] == {"samples": 200, "wall_s": 20.0, "iteration": 4}
    assert first["global"]["samples"] == first["residual"]["samples"] == first["all"]["samples"] == 300
    assert first_crossings(records[:2])["all"] is None
    # local leaves the global error aside: met where root-relative and residual are.
    records.insert(4, {"samples": 250, "wall_s": 25.0, "iteration": 5, "targets_met": targets_met(metrics(True, 50, 900, 15), T)})
    assert first_crossings(records)["local"]["samples"] == 250 and first_crossings(records)["all"]["samples"] == 300


# ------------------------------------------------------------------ during training


@pytest.fixture(scope="module")
def evaluated_run(tmp_path_factory, cmu_env) -> Path:
    """3 iterations, evaluated every iteration, 2 random starts, TensorBoard on."""
    out = tmp_path_factory.mktemp("eval") / "run"
    train(tiny(out, timesteps=3 * PER_ITER, eval_every=1, eval_random_starts=2, tensorboard=True))
    return out


def test_records_at_every_iteration_and_the_summary(evaluated_run: Path):
    records = read_evaluations(evaluated_run)
    # Before training, then after each of the 3 updates.
    assert [r["samples"] for r in records] == [0, PER_ITER, 2 * PER_ITER, 3 * PER_ITER]
    assert [r["iteration"] for r in records] == [0, 1, 2, 3]
    walls = [r["wall_s"] for r in records]
    assert all(b > a > 0 for a, b in zip(walls, walls[1:]))
    for r in records:
        f = r["frame0"]
        assert f["start_frame"] == 0 and 0 < f["completion"] <= 1
        assert f["num_frames"] == round(f["completion"] * f["clip_length"])
        assert r["random"]["num_episodes"] == 2
        assert r["targets_met"]["all"] == (r["targets_met"]["completes"] and r["targets_met"]["residual"]
                                           and r["targets_met"]["root_relative"] and r["targets_met"]["global"])
    summary = json.loads((evaluated_run / SUMMARY_NAME).read_text())
    assert summary["targets"]["root_relative_mm"] == 60.0  # the cartwheel's
    assert summary["latest"] == records[-1] and summary["evaluations"] == 4
    manifest = read_checkpoint(evaluated_run).manifest
    assert manifest["evaluation"] == summary
    assert manifest["train_wall_s"] >= records[-1]["wall_s"]


def test_final_record_equals_rfc_gym_eval_of_the_checkpoint(evaluated_run: Path):
    """The last evaluation used the final policy and the then-current statistics: the saved
    checkpoint, loaded from disk by rfc-gym eval, must give the very same frame-0 episode."""
    record = read_evaluations(evaluated_run)[-1]
    report = evaluate(evaluated_run, clip=CLIP, episodes=1, seed=0, start_modes=["frame0"])
    episode = report["results"]["frame0"]["episodes"][0]
    for key in ("num_frames", "completed", "mpjpe_global_mm", "mpjpe_root_relative_mm", "residual_force_mean_n"):
        assert record["frame0"][key] == pytest.approx(episode[key], rel=1e-9), key


def test_tensorboard_has_eval_scalars_at_the_samples_trained(evaluated_run: Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    records = read_evaluations(evaluated_run)
    (run,) = (evaluated_run / "tensorboard").iterdir()
    acc = EventAccumulator(str(run))
    acc.Reload()
    for tag, key in (("eval/completion", "completion"), ("eval/mpjpe_root_relative_mm", "mpjpe_root_relative_mm"),
                     ("eval/residual_force_n", "residual_force_mean_n")):
        events = acc.Scalars(tag)
        assert [e.step for e in events] == [r["samples"] for r in records]
        assert [e.value for e in events] == pytest.approx([r["frame0"][key] for r in records], rel=1e-5)
    assert [e.value for e in acc.Scalars("eval_random/completion")] == pytest.approx(
        [r["random"]["completion"] for r in records], rel=1e-5
    )
    assert "train/actor_grad_norm" in acc.Tags()["scalars"]


def test_evaluation_does_not_change_training(tmp_path: Path, cmu_env):
    """Same seed with and without the periodic evaluation: identical parameters and statistics."""
    runs = {}
    for every in (0, 1):
        out = tmp_path / f"every{every}"
        result = train(tiny(out, timesteps=2 * PER_ITER, eval_every=every, eval_random_starts=1))
        runs[every] = (result.model.policy.state_dict(), read_checkpoint(out))
    assert not (tmp_path / "every0" / EVALUATIONS_NAME).exists()
    for name, value in runs[0][0].items():
        assert th.equal(value, runs[1][0][name]), name
    with open(runs[0][1].vec_normalize_path, "rb") as a, open(runs[1][1].vec_normalize_path, "rb") as b:
        assert np.array_equal(pickle.load(a).obs_rms.mean, pickle.load(b).obs_rms.mean)


class KillAfterFirstCheckpoint(BaseCallback):
    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= PER_ITER:
            raise KeyboardInterrupt("simulated kill")

    def _on_step(self) -> bool:
        return True


def test_resume_keeps_earlier_records_and_continues_the_clock(tmp_path: Path, cmu_env):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(tiny(out, timesteps=3 * PER_ITER, eval_every=1, extra_callbacks=[KillAfterFirstCheckpoint()]))
    before = read_evaluations(out)
    assert [r["samples"] for r in before] == [0, PER_ITER]
    # A record past the checkpoint (as a kill between an evaluation and its checkpoint leaves).
    stale = dict(before[-1], samples=2 * PER_ITER, iteration=2)
    (out / EVALUATIONS_NAME).write_text("".join(json.dumps(r) + "\n" for r in before + [stale]))
    wall_at_checkpoint = read_checkpoint(out).manifest["train_wall_s"]
    train(tiny(out, resume=True, eval_every=1))
    after = read_evaluations(out)
    assert [r["samples"] for r in after] == [0, PER_ITER, 2 * PER_ITER, 3 * PER_ITER]
    assert after[:2] == before and after[2] != stale
    # The resumed session's clock starts where the checkpoint's left off.
    assert after[2]["wall_s"] > wall_at_checkpoint


def test_frozen_statistics_are_a_copy(tmp_path: Path, cmu_env):
    env = DummyVecEnv([lambda: gym.make(ENV_ID, clip=CLIP)])
    venv = VecNormalize(env, norm_reward=False)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, device="cpu",
                policy_kwargs={"net_arch": [8]})
    cb = ImitationEvalCallback(every=1, log_dir=tmp_path)
    cb.init_callback(model)
    rng = np.random.default_rng(0)
    venv.obs_rms.mean = rng.normal(size=venv.obs_rms.mean.shape)
    venv.obs_rms.var = rng.uniform(0.5, 2.0, size=venv.obs_rms.var.shape)
    frozen = cb._frozen_policy()
    obs = rng.normal(size=(1, *venv.observation_space.shape)).astype(np.float32)
    # By hand: SB3's normalisation (x - mean) / sqrt(var + eps), clipped at 10.
    expect = np.clip((obs - venv.obs_rms.mean) / np.sqrt(venv.obs_rms.var + venv.epsilon), -10, 10)
    np.testing.assert_allclose(frozen.normalize(obs), expect, rtol=1e-5)
    np.testing.assert_array_equal(frozen.normalize(obs), venv.normalize_obs(obs))
    venv.obs_rms.mean += 1.0  # training goes on
    assert not np.array_equal(frozen.normalize(obs), venv.normalize_obs(obs))
    venv.close()


def test_gym_make_training_env_as_rl_zoo_builds_it(tmp_path: Path, cmu_env):
    """No env id given: the callback reads it (and the clip) from the training env's spec."""
    from rfc_gym.wrappers.residual_regularizer import ResidualRegularizer

    venv = VecNormalize(DummyVecEnv([lambda: ResidualRegularizer(gym.make(ENV_ID, clip=CLIP))]), norm_reward=False)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, device="cpu", seed=0,
                policy_kwargs={"net_arch": [8]})
    cb = ImitationEvalCallback(every=1, log_dir=tmp_path, targets="backflip")
    model.learn(32, callback=cb)
    assert cb.env_id == ENV_ID and cb.env_kwargs["clip"] == CLIP
    assert [r["samples"] for r in read_evaluations(tmp_path)] == [0, 16, 32]
    assert json.loads((tmp_path / SUMMARY_NAME).read_text())["targets"]["residual_force_n"] == 15.4


def test_rl_zoo_yaml_callback_entry(tmp_path: Path, cmu_env):
    """The callback is usable from the RL Zoo YAML (``callback:``), and rfc-gym train reads its
    ``every`` from the same entry."""
    exp_manager = pytest.importorskip("rl_zoo3.exp_manager")
    import argparse

    import yaml

    from rfc_gym.sb3.recipe import find_config, load_hyperparams

    table = yaml.safe_load(find_config().read_text())
    entry = dict(table[ENV_ID], n_timesteps=32, n_envs=1, n_steps=16, batch_size=16,
                 callback=[{"rfc_gym.sb3.eval_callback.ImitationEvalCallback": {"every": 3}}])
    config = tmp_path / "ppo.yml"
    config.write_text(yaml.safe_dump({ENV_ID: entry}))
    manager = exp_manager.ExperimentManager(
        argparse.Namespace(), "ppo", ENV_ID, str(tmp_path / "logs"), config=str(config), verbose=0,
        device="cpu", env_kwargs={"clip": CLIP},
    )
    model, _ = manager.setup_experiment()
    (cb,) = [c for c in manager.callbacks if isinstance(c, ImitationEvalCallback)]
    assert cb.every == 3
    model.env.close()
    hp = load_hyperparams(ENV_ID, config)
    assert hp.callback_kwargs("rfc_gym.sb3.eval_callback.ImitationEvalCallback") == {"every": 3}
    # Any importable SB3 callback may be named (RL Zoo's rule); anything else is refused.
    sb3_own = dict(entry, callback="stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes")
    config.write_text(yaml.safe_dump({ENV_ID: sb3_own}))
    assert load_hyperparams(ENV_ID, config).callbacks == [("stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes", {})]
    for bad, words in (("rfc_gym.sb3.recipe.LinearSchedule", "not a stable_baselines3"), ("no.such.Callback", "cannot import")):
        config.write_text(yaml.safe_dump({ENV_ID: dict(entry, callback=bad)}))
        with pytest.raises(ValueError, match=words):
            load_hyperparams(ENV_ID, config)


def test_rfc_gym_eval_prints_when_targets_were_first_met(evaluated_run: Path, tmp_path: Path, capsys):
    import argparse
    import shutil

    from rfc_gym.cli import train_cmd

    run = tmp_path / "run"
    shutil.copytree(evaluated_run, run)
    # Mark the second evaluation as the first that completed, as if the policy had got there.
    records = read_evaluations(run)
    summary = json.loads((run / SUMMARY_NAME).read_text())
    summary["first_crossed"]["completes"] = {k: records[1][k] for k in ("samples", "wall_s", "iteration")}
    (run / SUMMARY_NAME).write_text(json.dumps(summary))
    parser = argparse.ArgumentParser(prog="rfc-gym")
    train_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", str(run), "--episodes", "1"])
    assert args.func(args) == 0
    lines = capsys.readouterr().out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("during training (4 evaluations"))
    assert lines[start + 1] == f"  completes: first met at {PER_ITER} samples, {records[1]['wall_s'] / 60:.1f} min"
    assert lines[start + 2:start + 9] == [f"  {k}: not yet met" for k in ("succeeds", "root_relative", "global", "residual", "local", "must", "all")]


def test_the_policy_that_first_met_each_target_is_kept(tmp_path: Path, cmu_env):
    """With the fall termination out of reach (root margin 10 m) the untrained policy completes
    the clip, so loose targets are first met before training: each first crossing leaves a
    snapshot ``milestones/itNNNNNN`` (one per evaluation that crossed something new, listing
    what), and rfc-gym eval of a snapshot gives that evaluation's frame-0 episode, not the final
    policy's (3 updates later)."""
    from rfc_gym.sb3.checkpoint import MILESTONE_DIR

    out = tmp_path / "run"
    train(tiny(out, timesteps=3 * PER_ITER, eval_every=1, env_kwargs={"termination_margin": 10.0},
               eval_targets="root_relative_mm=5000,global_mm=5000,residual_force_n=1000000"))
    records = read_evaluations(out)
    first = first_crossings(records)
    assert first["completes"]["iteration"] == 0 and first["all"]["iteration"] == 0
    by_iteration: dict[int, list[str]] = {}
    for key, where in first.items():
        if where is not None:
            by_iteration.setdefault(where["iteration"], []).append(key)
    folders = sorted(p.name for p in (out / MILESTONE_DIR).iterdir())
    assert folders == [f"it{i:06d}" for i in sorted(by_iteration)]
    for iteration, keys in by_iteration.items():
        snapshot = out / MILESTONE_DIR / f"it{iteration:06d}"
        manifest = json.loads((snapshot / "manifest.json").read_text())
        assert sorted(manifest["milestone"]) == sorted(keys)
        assert manifest["num_timesteps"] == iteration * PER_ITER
        report = evaluate(snapshot, clip=CLIP, episodes=1, seed=0, start_modes=["frame0"])
        episode = report["results"]["frame0"]["episodes"][0]
        for key in ("num_frames", "mpjpe_root_relative_mm", "residual_force_mean_n"):
            assert records[iteration]["frame0"][key] == pytest.approx(episode[key], rel=1e-9), key
    assert records[0]["frame0"]["residual_force_mean_n"] != records[-1]["frame0"]["residual_force_mean_n"]

    # A snapshot packages like a run (rfc_gym.models.package), the milestone noted.
    from rfc_gym import models

    shipped = models.package(out / MILESTONE_DIR / "it000000", tmp_path / "models" / "first")
    manifest = json.loads(shipped.read_text())
    assert manifest["num_timesteps"] == 0 and "all" in manifest["milestone"]
    report = evaluate(shipped.parent, clip=CLIP, episodes=1, seed=0, start_modes=["frame0"])
    assert report["results"]["frame0"]["episodes"][0]["mpjpe_root_relative_mm"] == pytest.approx(
        records[0]["frame0"]["mpjpe_root_relative_mm"], rel=1e-9)


def test_the_summary_says_which_targets_it_used(tmp_path: Path, capsys):
    """A clip of the paper is judged by the original's numbers on it; any other clip by generic
    targets, and the summary says so instead of naming another clip."""
    from dataclasses import asdict

    from rfc_gym.cli.train_cmd import print_first_crossings
    from rfc_gym.sb3.eval_callback import GENERIC_TARGETS

    for targets, words in ((CLIP_TARGETS["jump_kick"], "the original's numbers on jump_kick: root-relative 41 mm, "
                            "global 164 mm, residual 21.3 N, success):"),
                           (GENERIC_TARGETS, "no original numbers for this clip, generic targets: root-relative 100 mm):")):
        (tmp_path / SUMMARY_NAME).write_text(json.dumps({"targets": asdict(targets), "evaluations": 3, "first_crossed": {}}))
        print_first_crossings(tmp_path)
        assert capsys.readouterr().out.splitlines()[0] == f"during training (3 evaluations from frame 0; {words}"
