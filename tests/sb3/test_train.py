"""``rfc-gym train``: tiny real PPO runs on the cartwheel clip, a simulated kill, exact resume,
refused corrupt / mismatched checkpoints, and the vector-env regulariser against hand values.

Sizes are tiny (2 envs × 16 steps = 32 samples per iteration) so each run takes a few seconds;
the numbers checked (sample counts, VecNormalize counts, learning-rate schedule position) are
derived by hand in the comments, never read back from the code under test.
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from rfc_gym.sb3.checkpoint import MANIFEST_NAME, CheckpointError, check_model_zip, read_checkpoint  # noqa: E402
from rfc_gym.sb3.train import train  # noqa: E402
from rfc_gym.sb3.recipe import find_config  # noqa: E402
from conftest import copy_run, tiny_train_config as tiny  # noqa: E402

ENV_ID = "RFCHumanoid-Implicit-v0"
CLIP = "cartwheel"
N_ENVS, N_STEPS, BATCH = 2, 16, 32
PER_ITER = N_ENVS * N_STEPS  # 32 samples per iteration
# VecNormalize's RunningMeanStd starts at count = epsilon = 1e-4; each reset adds one obs per
# sub-env, each step one obs per sub-env (an auto-reset returns the new episode's first obs
# in place of the last one, so still one per step).
RMS_EPS = 1e-4




def obs_count(path: Path) -> float:
    with open(path, "rb") as fh:
        return float(pickle.load(fh).obs_rms.count)


@pytest.fixture(scope="module")
def one_iteration_run(tmp_path_factory, cmu_env) -> Path:
    """A finished 1-iteration run (32 samples), reused read-only (tests copy it to modify it)."""
    out = tmp_path_factory.mktemp("run") / "run"
    train(tiny(out, timesteps=PER_ITER))
    return out




def cli(argv: list[str]) -> int:
    from rfc_gym.cli import train_cmd

    parser = argparse.ArgumentParser(prog="rfc-gym")
    train_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


class KillAfterFirstCheckpoint(BaseCallback):
    """Raises at the first rollout start after the update of iteration 1, after the checkpoint
    callback (earlier in the list) has saved: the process "dies" with iteration 2 not started."""

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= PER_ITER:
            raise KeyboardInterrupt("simulated kill")

    def _on_step(self) -> bool:
        return True


class RecordLR(BaseCallback):
    """At each rollout start (after the previous update), record progress_remaining and the lr
    SB3 set on the optimizer for that update."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[tuple[int, float, float]] = []

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps > 0:
            lr = self.model.policy.optimizer.param_groups[0]["lr"]
            self.seen.append((self.model.num_timesteps, self.model._current_progress_remaining, lr))

    def _on_step(self) -> bool:
        return True


def test_first_run_manifest_and_normalisation(one_iteration_run: Path):
    ckpt = read_checkpoint(one_iteration_run)
    m = ckpt.manifest
    assert (m["env_id"], m["clip"], m["num_timesteps"], m["iteration"]) == (ENV_ID, CLIP, PER_ITER, 1)
    assert (m["n_envs"], m["n_steps"], m["batch_size"], m["samples_per_iteration"]) == (N_ENVS, N_STEPS, BATCH, PER_ITER)
    # 2 reset observations + 16 steps × 2 envs.
    assert obs_count(ckpt.vec_normalize_path) == pytest.approx(RMS_EPS + N_ENVS + PER_ITER)
    # The paper's hyper-parameters came from the YAML: gamma 0.95, lambda 0.95, 10 epochs, clip 0.2.
    hp = m["hyperparams"]
    assert (hp["gamma"], hp["gae_lambda"], hp["n_epochs"], hp["clip_range"]) == (0.95, 0.95, 10, 0.2)
    from stable_baselines3 import PPO

    model = PPO.load(ckpt.model_path, device="cpu")
    assert type(model.policy).__name__ == "RFCPolicy"
    assert model.policy.value_lr_ratio == pytest.approx(6.0)
    # The fixed std 0.1 everywhere (100 N of residual noise at the registered x1000 unit, before any
    # completion); the manifest holds the kwargs the run gave, which here is the clip alone.
    assert model.policy.log_std.exp().detach().numpy() == pytest.approx(0.1)
    assert m["env_kwargs"] == {"clip": CLIP}
    assert model.action_space.high[-6:] == pytest.approx(1.0)
    assert model.num_timesteps == PER_ITER


def test_kill_then_resume_continues_exactly(tmp_path: Path, cmu_env):
    # A YAML with a linear lr schedule, so the schedule position after resume is observable:
    # lin_1e-4 → lr = 1e-4 · progress_remaining, progress_remaining = 1 − num_timesteps / 96.
    table = yaml.safe_load(find_config().read_text())
    table[ENV_ID]["learning_rate"] = "lin_1e-4"
    config = tmp_path / "ppo.yml"
    config.write_text(yaml.safe_dump(table))
    out = tmp_path / "run"
    total = 3 * PER_ITER  # 96

    with pytest.raises(KeyboardInterrupt):
        train(tiny(out, timesteps=total, config=config, extra_callbacks=[KillAfterFirstCheckpoint()]))
    killed = read_checkpoint(out)
    assert (killed.num_timesteps, killed.iteration, killed.manifest["total_timesteps"]) == (PER_ITER, 1, total)
    count_after_kill = obs_count(killed.vec_normalize_path)
    assert count_after_kill == pytest.approx(RMS_EPS + N_ENVS + PER_ITER)

    recorder = RecordLR()
    result = train(tiny(out, timesteps=None, resume=True, config=config, n_envs=None, n_steps=None,
                        batch_size=None, extra_callbacks=[recorder]))
    done = result.checkpoint
    assert (done.num_timesteps, done.iteration) == (total, 3)
    # Statistics continued: + 2 reset obs (the envs restart) + 2 iterations × 32 steps.
    assert obs_count(done.vec_normalize_path) == pytest.approx(count_after_kill + N_ENVS + 2 * PER_ITER)
    # Before the update of iteration 2, num_timesteps = 64: progress 1 − 64/96 = 1/3, lr = 1e-4/3.
    # (A restarted schedule would give progress 1 − 32/64 = 0.5 there.)
    at = {steps: (progress, lr) for steps, progress, lr in recorder.seen}
    assert at[2 * PER_ITER] == pytest.approx((1.0 / 3.0, 1e-4 / 3.0))
    assert result.model.num_timesteps == total and result.model._total_timesteps == total
    # The older checkpoints are pruned to the newest two.
    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert names == ["model_it000002.zip", "model_it000003.zip", "vec_normalize_it000002.pkl", "vec_normalize_it000003.pkl"]


def test_cli_train_and_resume(tmp_path: Path, cmu_env, capsys):
    out = tmp_path / "cli_run"
    common = ["train", "--env", ENV_ID, "--clip", CLIP, "--out", str(out), "--n-envs", "2", "--n-steps", "16",
              "--batch-size", "32", "--checkpoint-every", "1", "--threads", "1", "--update-threads", "1", "--vec-env", "dummy",
              "--no-progress", "--quiet"]
    assert cli([*common, "--timesteps", "32"]) == 0
    assert json.loads((out / MANIFEST_NAME).read_text())["num_timesteps"] == 32
    # Starting over in the same folder without --resume is refused.
    with pytest.raises(CheckpointError, match="--resume"):
        cli([*common, "--timesteps", "32"])
    assert cli([*common, "--timesteps", "64", "--resume"]) == 0
    m = json.loads((out / MANIFEST_NAME).read_text())
    assert (m["num_timesteps"], m["iteration"]) == (64, 2)
    assert "64 samples" in capsys.readouterr().out


def test_truncated_model_refused(one_iteration_run: Path, tmp_path: Path):
    run = copy_run(one_iteration_run, tmp_path)
    model = run / read_checkpoint(run).manifest["files"]["model"]["path"]
    data = model.read_bytes()
    model.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError) as err:
        train(tiny(run, timesteps=2 * PER_ITER, resume=True))
    assert str(model) in str(err.value) and "corrupt" in str(err.value)
    # Without a manifest to compare with, the zip itself is recognised as truncated.
    with pytest.raises(CheckpointError, match="truncated"):
        check_model_zip(model)


def test_edited_statistics_refused(one_iteration_run: Path, tmp_path: Path):
    run = copy_run(one_iteration_run, tmp_path)
    stats = run / read_checkpoint(run).manifest["files"]["vec_normalize"]["path"]
    stats.write_bytes(stats.read_bytes() + b"\0")
    with pytest.raises(CheckpointError, match="VecNormalize statistics file .* is corrupt"):
        read_checkpoint(run)


def test_damaged_manifest_refused(one_iteration_run: Path, tmp_path: Path):
    run = copy_run(one_iteration_run, tmp_path)
    text = (run / MANIFEST_NAME).read_text()
    (run / MANIFEST_NAME).write_text(text[: len(text) // 2])
    with pytest.raises(CheckpointError, match="not valid JSON"):
        read_checkpoint(run)


@pytest.mark.parametrize(
    ("change", "field"),
    [({"clip": "backflip"}, "clip"), ({"env_id": "RFCHumanoid-Explicit-v0"}, "env_id"), ({"n_steps": 8}, "n_steps")],
)
def test_mismatched_resume_refused(one_iteration_run: Path, tmp_path: Path, change: dict, field: str):
    run = copy_run(one_iteration_run, tmp_path)
    with pytest.raises(CheckpointError, match=field) as err:
        train(tiny(run, timesteps=2 * PER_ITER, resume=True, **change))
    assert "--out" in str(err.value)  # the message names the fix


def test_changed_observation_shape_refused(one_iteration_run: Path, tmp_path: Path):
    run = copy_run(one_iteration_run, tmp_path)
    manifest = json.loads((run / MANIFEST_NAME).read_text())
    manifest["obs_shape"] = [manifest["obs_shape"][0] + 1]  # as if the env's observation had changed
    (run / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="obs_shape"):
        train(tiny(run, timesteps=2 * PER_ITER, resume=True))


def test_compute_dtype_trains_resumes_and_is_kept(one_iteration_run: Path, tmp_path: Path):
    assert read_checkpoint(one_iteration_run).manifest["compute_dtype"] == "float32"
    run = copy_run(one_iteration_run, tmp_path)
    with pytest.raises(CheckpointError, match="compute_dtype=float32"):
        train(tiny(run, timesteps=2 * PER_ITER, resume=True, compute_dtype="bfloat16"))
    fresh = train(tiny(tmp_path / "bf16", timesteps=PER_ITER, compute_dtype="bfloat16"))
    assert fresh.model.policy.compute_dtype == "bfloat16"
    assert fresh.checkpoint.manifest["compute_dtype"] == "bfloat16"
    resumed = train(tiny(tmp_path / "bf16", timesteps=2 * PER_ITER, resume=True))  # keeps the run's dtype
    assert resumed.model.policy.compute_dtype == "bfloat16" and resumed.model.num_timesteps == 2 * PER_ITER


def test_resume_without_checkpoint_refused(tmp_path: Path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        train(tiny(tmp_path / "empty", timesteps=PER_ITER, resume=True))


def test_vec_regularizer_reward_by_hand(cmu_env):
    import gymnasium as gym

    import rfc_gym  # noqa: F401 - registers the ids
    from rfc_gym.sb3.vec_regularizer import VecResidualRegularizer

    def make():  # the paper's x100 unit, in a +-10 Box
        return gym.make(ENV_ID, clip=CLIP, start_frame=0, residual_scale=100.0, residual_bound=10.0)

    plain, wrapped = DummyVecEnv([make, make]), VecResidualRegularizer(DummyVecEnv([make, make]))
    plain.reset(), wrapped.reset()
    n = plain.action_space.shape[0]
    actions = np.zeros((2, n))
    # r_reg scores η in the paper's units (N / 100): η = action × residual_scale (100 N) / 100.
    # env 0: η = (0.1, −0.2, 0.3, 0, 0.5, −0.1), ‖η‖² = 0.40 → r_reg = e^−0.40
    actions[0, -6:] = [0.1, -0.2, 0.3, 0.0, 0.5, -0.1]
    # env 1: η = (20, 0, …) is clipped to the Box bound (10, 0, …) by the env: r_reg = e^−100
    actions[1, -6] = 20.0
    _, r_plain, _, _ = plain.step(actions)
    _, r_wrapped, _, infos = wrapped.step(actions)
    expected = np.array([math.exp(-0.40), math.exp(-100.0)])
    assert [info["reward_residual"] for info in infos] == pytest.approx(expected)
    # Same deterministic start state, so the imitation rewards agree; w_reg = 0.1.
    assert r_wrapped - r_plain == pytest.approx(0.1 * expected, abs=1e-6)
    plain.close(), wrapped.close()


@pytest.mark.parametrize("env_id", ["RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0"])
def test_residual_norms_from_actions_match_the_env_info(env_id: str, cmu_env):
    """The TensorBoard residual magnitudes of the fast env (computed from the actions) equal the
    norms of the world-frame wrenches the single env reports in its info."""
    import gymnasium as gym

    from rfc_gym.sb3.train_env import make_train_env, residual_action_layout

    venv = make_train_env(env_id, 1, seed=0, env_kwargs={"clip": CLIP}, kind="dummy")
    layout = residual_action_layout(venv)
    venv.close()
    env = gym.make(env_id, clip=CLIP, start_frame=5)
    env.reset(seed=0)
    # SB3's clipped actions, which the callback reads: within the Box (an Explicit hand's is narrower).
    action = np.clip(np.random.default_rng(1).uniform(-1, 1, size=env.action_space.shape), env.action_space.low,
                     env.action_space.high)
    _, _, _, _, info = env.step(action)
    force, torque = layout.norms(action[None])
    assert force[0] == pytest.approx(np.linalg.norm(info["residual_force"], axis=-1).mean(), rel=1e-9)
    assert torque[0] == pytest.approx(np.linalg.norm(info["residual_torque"], axis=-1).mean(), rel=1e-9)
    assert force[0] > 1.0  # a real wrench (scale 100 N per unit), not a trivial 0 = 0
    env.close()


def test_default_path_uses_the_fast_vector_env(tmp_path: Path, cmu_env):
    result = train(tiny(tmp_path / "fast", timesteps=PER_ITER, vec_env="auto"))
    assert result.checkpoint.manifest["vec_env"] == "RFCSB3VecEnv"
    assert result.checkpoint.num_timesteps == PER_ITER
    assert obs_count(result.checkpoint.vec_normalize_path) == pytest.approx(RMS_EPS + N_ENVS + PER_ITER)


# ------------------------------------------------------------------ torch threads per phase
class RecordThreads(BaseCallback):
    """Torch's thread count seen in the rollout (every env step) and inside PPO.train itself."""

    def __init__(self) -> None:
        super().__init__()
        self.rollout: set[int] = set()
        self.update: set[int] = set()

    def _on_training_start(self) -> None:
        import torch as th

        inner = self.model.train

        def train_and_record() -> None:
            self.update.add(th.get_num_threads())
            inner()

        self.model.train = train_and_record

    def _on_step(self) -> bool:
        import torch as th

        self.rollout.add(th.get_num_threads())
        return True


def test_torch_threads_switch_between_rollout_and_update(tmp_path: Path, cmu_env):
    recorder = RecordThreads()
    # One iteration: one rollout, then one update (2 threads on a busy shared machine are slow).
    train(tiny(tmp_path / "run", timesteps=PER_ITER, threads=1, update_threads=2, extra_callbacks=[recorder]))
    assert recorder.rollout == {1} and recorder.update == {2}


# ------------------------------------------------------------------ --cvae: motion synthesis
# Tiny CVAE (as tests/wrappers/test_kinematic_targets.py): p = 4 past, f = 5 future frames, z_dim = 8.
CVAE_P, CVAE_F, CVAE_Z = 4, 5, 8
NH = 52  # skeleton 08 hinges
SYNTH_ID = "RFCHumanoidSynthesis-Implicit-v0"


@pytest.fixture(scope="module")
def cvae_dir(tmp_path_factory, cmu_env) -> Path:
    import torch

    from rfc_gym.kinematic.train import train_cvae

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("tiny_cvae")
    train_cvae(
        ["cartwheel"], out, epochs=2, windows_per_epoch=64, batch_size=32, p=CVAE_P, f=CVAE_F, z_dim=CVAE_Z,
        hidden_size=16, mlp_sizes=(16,), progress=False, checkpoint_every=2, heldout_fraction=0.0,
    )
    return out


def test_cli_cvae_trains_the_synthesis_id_and_resumes(tmp_path: Path, cvae_dir: Path, cmu_env, monkeypatch, capsys):
    # Give --cvae as a relative path: the manifest must hold the absolute one.
    monkeypatch.chdir(cvae_dir.parent)
    out = tmp_path / "synth"
    common = ["train", "--env", ENV_ID, "--clip", CLIP, "--out", str(out), "--n-envs", "2", "--n-steps", "16",
              "--batch-size", "32", "--threads", "1", "--update-threads", "1", "--no-progress", "--quiet"]
    assert cli([*common, "--cvae", cvae_dir.name, "--timesteps", "32"]) == 0
    m = json.loads((out / MANIFEST_NAME).read_text())
    assert m["env_id"] == SYNTH_ID and m["hyperparams_entry"] == SYNTH_ID
    assert m["cvae"] == str(cvae_dir.resolve()) and m["env_kwargs"]["cvae_model"] == str(cvae_dir.resolve())
    assert m["vec_env"] == "DummyVecEnv"  # the fast vector env does not batch the CVAE wrapper
    # Observation (x, x̂, x̂_root, z): the env's own without phase (1 + 4 + 52 + 3 + 3 + 52 = 115),
    # the next target state (13 + 2·52 = 117), the target root offset (3) and z (8).
    assert m["obs_shape"] == [(1 + 4 + NH + 3 + 3 + NH) + (13 + 2 * NH) + 3 + CVAE_Z]
    assert m["num_timesteps"] == 32 and m["hyperparams"]["gamma"] == 0.95
    # --resume without --cvae uses the run's own CVAE (from another working directory).
    monkeypatch.chdir(tmp_path)
    assert cli([*common, "--timesteps", "64", "--resume"]) == 0
    m = json.loads((out / MANIFEST_NAME).read_text())
    assert (m["env_id"], m["num_timesteps"], m["iteration"]) == (SYNTH_ID, 64, 2)
    assert f"({SYNTH_ID})" in capsys.readouterr().out
    # Another CVAE is another run.
    other = tmp_path / "other_cvae"
    shutil.copytree(cvae_dir, other)
    with pytest.raises(CheckpointError, match="cvae") as err:
        cli([*common, "--timesteps", "96", "--resume", "--cvae", str(other)])
    assert "--out" in str(err.value)
    # rfc-gym eval knows synthesis runs: episodes run to the horizon (or a fall), never to the clip's end.
    from rfc_gym.sb3.evaluate import evaluate

    report = evaluate(out, episodes=1, start_modes=("frame0",))
    assert report["env_id"] == SYNTH_ID
    ep = report["results"]["frame0"]["episodes"][0]
    # Frames (states) from the start to the horizon: the start state + 900 steps (30 s), not the
    # 196-frame clip.
    assert ep["clip_length"] == 901
    assert ep["num_frames"] - 1 < 900 and not ep["completed"]  # an untrained policy falls first


def test_synthesis_ids_need_a_cvae_and_no_fast_env(tmp_path: Path):
    from rfc_gym.sb3.train_env import make_train_env

    with pytest.raises(ValueError, match="--cvae"):
        train(tiny(tmp_path / "run", env_id=SYNTH_ID, timesteps=PER_ITER))
    with pytest.raises(ValueError, match="--vec-env"):
        make_train_env(SYNTH_ID, 2, seed=0, env_kwargs={"clip": CLIP, "cvae_model": "x"}, kind="fast")


def test_subproc_residual_layout_without_pickling_the_simulation(cmu_env):
    """SubprocVecEnv cannot send MuJoCo objects back; the layout's scale comes from the kwargs."""
    from rfc_gym.sb3.train_env import make_train_env, residual_action_layout

    venv = make_train_env(ENV_ID, 1, seed=0, env_kwargs={"clip": CLIP, "residual_scale": 50.0}, kind="subproc")
    try:
        layout = residual_action_layout(venv, {"clip": CLIP, "residual_scale": 50.0})
        # Implicit: one residual body (the root), 52 hinge actions before the 6 residual ones.
        assert (layout.mode, layout.num_joint_actions, layout.num_bodies, layout.scale) == ("implicit", NH, 1, 50.0)
        assert residual_action_layout(venv).scale == 1000.0  # the env's default (the paper: 100)
    finally:
        venv.close()


def test_resolve_env_routes_every_residual_mode(tmp_path: Path, monkeypatch):
    from rfc_gym.sb3.train_env import resolve_env

    monkeypatch.chdir(tmp_path)
    absolute = str(tmp_path / "cvae")
    for base, synth in (("RFCHumanoid-Implicit-v0", "RFCHumanoidSynthesis-Implicit-v0"),
                        ("RFCHumanoid-Explicit-v0", "RFCHumanoidSynthesis-Explicit-v0"),
                        ("RFCHumanoid-NoResidual-v0", "RFCHumanoidSynthesis-NoResidual-v0")):
        assert resolve_env(base, "cvae", {"clip": CLIP}) == (synth, {"clip": CLIP, "cvae_model": absolute})
        assert resolve_env(synth, "cvae", {}) == (synth, {"cvae_model": absolute})
        assert resolve_env(base, None, {"clip": CLIP}) == (base, {"clip": CLIP})
    # The env kwarg form is the same CVAE, made absolute; two different CVAEs are refused.
    assert resolve_env(ENV_ID, None, {"cvae_model": "cvae"}) == (SYNTH_ID, {"cvae_model": absolute})
    assert resolve_env(ENV_ID, absolute, {"cvae_model": "cvae"}) == (SYNTH_ID, {"cvae_model": absolute})
    with pytest.raises(ValueError, match="two CVAEs"):
        resolve_env(ENV_ID, "cvae", {"cvae_model": "other"})


def test_tensorboard_callback_means_by_hand():
    """The per-iteration scalars are plain means over the rollout's steps and envs."""
    from types import SimpleNamespace

    from rfc_gym.sb3.callbacks import RFCTensorboardCallback

    recorded: dict[str, float] = {}
    cb = RFCTensorboardCallback()
    cb.model = SimpleNamespace(logger=SimpleNamespace(record=lambda k, v: recorded.__setitem__(k, v)))
    cb._on_rollout_start()
    steps = [
        ([{"reward_pose": 0.2, "unstable": False, "residual_force": np.array([[3.0, 4.0, 0.0]])},
          {"reward_pose": np.float64(0.4), "unstable": True, "residual_force": np.array([[0.0, 0.0, 1.0]])}],
         [False, True]),
        ([{"reward_pose": 0.6, "unstable": False, "reward_note": "not a number"},
          {"reward_pose": 1.0, "unstable": False}],
         [False, False]),
    ]
    for infos, dones in steps:
        cb.locals = {"infos": infos, "dones": np.array(dones)}
        cb._on_step()
    cb._on_rollout_end()
    assert recorded["rfc/reward_pose"] == pytest.approx((0.2 + 0.4 + 0.6 + 1.0) / 4)
    assert recorded["rfc/unstable_rate"] == pytest.approx(1 / 4)
    assert recorded["rfc/residual_force_n"] == pytest.approx((5.0 + 1.0) / 2)  # ‖(3,4,0)‖, ‖(0,0,1)‖
    assert recorded["rfc/episode_length"] == 1.0  # env 1 ended after its first step
    assert "rfc/reward_note" not in recorded
