"""``rfc-gym eval``: rollouts are frame-aligned with the reference, and the metrics of a real
rollout agree with values computed independently here (MuJoCo forward kinematics of the
reference qpos, NumPy norms), on a tiny model trained for one iteration."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402

import rfc_gym  # noqa: E402, F401 - registers the env ids
from rfc_gym.sb3.evaluate import evaluate, load_policy, record_metrics, rollout_episode  # noqa: E402
from rfc_gym.sb3.train import TrainConfig, train  # noqa: E402

ENV_ID = "RFCHumanoid-Implicit-v0"
CLIP = "cartwheel"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, cmu_env) -> Path:
    out = tmp_path_factory.mktemp("eval") / "run"
    train(TrainConfig(env_id=ENV_ID, clip=CLIP, out_dir=out, timesteps=32, n_envs=2, n_steps=16, batch_size=32,
                      progress_bar=False, tensorboard=False, verbose=0, threads=1, update_threads=1,
                      vec_env="dummy"))
    return out


def reference_fk(env: gym.Env, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World body positions / quats of the reference qpos at ``frames``, by MuJoCo FK on a fresh
    MjData (world body dropped)."""
    base = env.unwrapped
    data = mujoco.MjData(base.model)
    pos, quat = [], []
    for i in frames:
        data.qpos[:] = base.reference.qpos[i]
        mujoco.mj_kinematics(base.model, data)
        pos.append(data.xpos[1:].copy())
        quat.append(data.xquat[1:].copy())
    return np.asarray(pos), np.asarray(quat)


def test_rollout_from_frame0_is_aligned_and_starts_on_the_reference(run_dir: Path):
    policy = load_policy(run_dir)
    env = gym.make(ENV_ID, clip=CLIP)
    rec = rollout_episode(env, policy.act, start_frame=0)
    T = len(rec.sim_pos)
    assert T >= 2 and rec.start_frame == 0
    # One reference frame per step, from 0.
    np.testing.assert_array_equal(rec.ref_index, np.arange(T))
    # The reference the metrics compare with is the FK of the reference qpos at those frames.
    pos, quat = reference_fk(env, rec.ref_index)
    np.testing.assert_allclose(rec.ref_pos, pos, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(rec.ref_quat * quat, axis=-1)), 1.0, atol=1e-9)
    # Reset puts the humanoid exactly in reference frame 0: zero error at the first frame.
    assert np.linalg.norm(rec.sim_pos[0] - rec.ref_pos[0], axis=-1).max() < 1e-6
    # The simulated bodies are the live ones (they moved; the world body is not among them).
    assert rec.sim_pos.shape == (T, env.unwrapped.model.nbody - 1, 3)
    assert np.abs(rec.sim_pos[-1] - rec.sim_pos[0]).max() > 1e-4

    m = record_metrics(rec)
    errors = np.linalg.norm(rec.sim_pos - pos, axis=-1)  # (T, nb) metres
    assert m["mpjpe_global_mm"] == pytest.approx(1000 * errors.mean())
    assert m["max_body_error_m"] == pytest.approx(errors.max())
    assert m["num_frames"] == T and m["clip_length"] == env.unwrapped.reference.num_frames
    assert m["completed"] == (rec.ref_index[-1] == env.unwrapped.reference.num_frames - 1 and not rec.terminated)
    # Residual force: the env's |info["residual_force"]| per step (Implicit: one body).
    assert rec.residual_force.shape == (T - 1, 1, 3)
    assert m["residual_force_mean_n"] == pytest.approx(np.linalg.norm(rec.residual_force[:, 0], axis=-1).mean())
    # Deterministic policy, deterministic start: the same rollout again.
    again = rollout_episode(env, policy.act, start_frame=0)
    np.testing.assert_array_equal(again.sim_pos, rec.sim_pos)
    env.close()


def test_zero_action_has_zero_residual_and_random_start_lengths(cmu_env):
    env = gym.make(ENV_ID, clip=CLIP)
    n = env.action_space.shape[0]
    rec = rollout_episode(env, lambda obs: np.zeros(n), start_frame="random", seed=3)
    T_ref = env.unwrapped.reference.num_frames
    assert 0 <= rec.start_frame <= T_ref - 2
    np.testing.assert_array_equal(rec.ref_index, rec.start_frame + np.arange(len(rec.sim_pos)))
    m = record_metrics(rec)
    # Zero normalised residual action → zero force and torque (0 × scale).
    assert m["residual_force_mean_n"] == 0.0 and m["residual_torque_mean_nm"] == 0.0
    assert m["clip_length"] == T_ref - rec.start_frame
    assert np.linalg.norm(rec.sim_pos[0] - rec.ref_pos[0], axis=-1).max() < 1e-6
    env.close()


def test_no_residual_env_reports_zero_residual(cmu_env):
    env = gym.make("RFCHumanoid-NoResidual-v0", clip=CLIP)
    n = env.action_space.shape[0]
    rec = rollout_episode(env, lambda obs: np.zeros(n), start_frame=0, max_steps=3)
    assert len(rec.sim_pos) == 4 and rec.residual_force.shape == (3, 0, 3)
    assert record_metrics(rec)["residual_force_mean_n"] == 0.0
    env.close()


def test_eval_report_and_cli(run_dir: Path, capsys):
    report = evaluate(run_dir, episodes=2)
    assert report["clip"] == CLIP and report["env_id"] == ENV_ID  # both from the run's manifest
    for mode in ("frame0", "random"):
        agg = report["results"][mode]["aggregate"]
        eps = report["results"][mode]["episodes"]
        assert agg["num_episodes"] == 2 and len(eps) == 2
        assert agg["mpjpe_global_mm"] == pytest.approx(np.mean([e["mpjpe_global_mm"] for e in eps]))
        assert 0.0 <= agg["success_rate"] <= 1.0
    assert all(e["start_frame"] == 0 for e in report["results"]["frame0"]["episodes"])

    from rfc_gym.cli import train_cmd

    parser = argparse.ArgumentParser(prog="rfc-gym")
    train_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", str(run_dir), "--clip", CLIP, "--episodes", "1", "--json"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["results"]["frame0"]["aggregate"]["num_episodes"] == 1
    args = parser.parse_args(["eval", str(run_dir), "--episodes", "1"])
    assert args.func(args) == 0
    table = capsys.readouterr().out
    assert "MPJPE global (mm)" in table and "frame0" in table and "random" in table


def test_eval_from_given_start_frames(run_dir: Path, capsys):
    """--start-frames: one episode per frame, starting on it; its end frame is where the reference
    was when it ended (the clip's last frame exactly when it completed)."""
    report = evaluate(run_dir, episodes=1, start_modes=("frame0",), start_frames=(0, 30, 83))
    eps = report["results"]["frames"]["episodes"]
    last = gym.make(ENV_ID, clip=CLIP).unwrapped.reference.num_frames - 1
    assert [e["start_frame"] for e in eps] == [0, 30, 83]
    for e in eps:
        assert e["end_frame"] == e["start_frame"] + e["num_frames"] - 1
        assert e["completed"] == (e["end_frame"] == last)
    assert eps[2]["end_frame"] == last  # one step from the end: nothing to fall in
    assert eps[0]["end_frame"] == report["results"]["frame0"]["episodes"][0]["end_frame"]  # deterministic

    from rfc_gym.cli import train_cmd

    parser = argparse.ArgumentParser(prog="rfc-gym")
    train_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", str(run_dir), "--episodes", "1", "--start-frames", "10,40"])
    assert args.func(args) == 0
    table = capsys.readouterr().out
    assert "reached frame" in table and "│          10 │" in table
    with pytest.raises(SystemExit):
        parser.parse_args(["eval", str(run_dir), "--start-frames", "ten"])
    with pytest.raises(ValueError, match=r"start_frame.*\[0, 83\]"):
        evaluate(run_dir, episodes=1, start_modes=(), start_frames=(84,))


def test_eval_can_override_the_runs_env_kwargs(run_dir: Path, capsys):
    """--env-kwarg: the episode is the one of an env built with the run's kwargs and the override
    (here the anchored reference), and a misspelt name is refused naming the right one."""
    report = evaluate(run_dir, episodes=1, start_modes=("frame0",), env_kwargs={"anchor_root": True})
    assert report["env_kwargs_override"] == {"anchor_root": True}
    policy = load_policy(run_dir)
    env = gym.make(ENV_ID, **{**policy.env_kwargs, "clip": CLIP, "anchor_root": True})
    assert env.unwrapped.reference.report["ground"]["anchor"]["anchored"]
    by_hand = record_metrics(rollout_episode(env, policy.act, 0))
    got = report["results"]["frame0"]["episodes"][0]
    assert got["mpjpe_global_mm"] == pytest.approx(by_hand["mpjpe_global_mm"])
    plain = evaluate(run_dir, episodes=1, start_modes=("frame0",))["results"]["frame0"]["episodes"][0]
    assert got["mpjpe_global_mm"] != pytest.approx(plain["mpjpe_global_mm"])

    from rfc_gym.cli import train_cmd

    parser = argparse.ArgumentParser(prog="rfc-gym")
    train_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", str(run_dir), "--episodes", "1", "--env-kwarg", "anchor_root=True"])
    assert args.func(args) == 0
    assert "with anchor_root=True" in " ".join(capsys.readouterr().out.split())  # (rich wraps the title)
    args = parser.parse_args(["eval", str(run_dir), "--env-kwarg", "anchor_rot=True"])
    with pytest.raises(ValueError, match="did you mean anchor_root"):
        args.func(args)


def test_eval_of_a_bare_zip_needs_an_env_id(run_dir: Path, tmp_path: Path):
    model = next((run_dir / "checkpoints").glob("model_it*.zip"))
    bare = tmp_path / "policy.zip"
    bare.write_bytes(model.read_bytes())
    with pytest.raises(ValueError, match="--env"):
        load_policy(bare)
    # With --env but no statistics: refused (a normalised policy on raw observations acts wrongly),
    # unless the caller says the policy was trained without normalisation.
    from rfc_gym.sb3.loading import PairingError

    with pytest.raises(PairingError, match="--no-normalize"):
        load_policy(bare, env_id=ENV_ID)
    assert load_policy(bare, env_id=ENV_ID, normalize=False).obs_rms is None
    # An iteration-numbered statistics file beside a renamed model is not guessed at; given
    # explicitly (the same checkpoint) it is used, and so is a vecnormalize.pkl beside it.
    stats = next((run_dir / "checkpoints").glob("vec_normalize_it*.pkl"))
    (tmp_path / stats.name).write_bytes(stats.read_bytes())
    with pytest.raises(PairingError):
        load_policy(bare, env_id=ENV_ID)
    policy = load_policy(bare, env_id=ENV_ID, vec_normalize=tmp_path / stats.name)
    assert policy.obs_rms is not None and policy.env_id == ENV_ID
    (tmp_path / "vecnormalize.pkl").write_bytes(stats.read_bytes())
    assert load_policy(bare, env_id=ENV_ID).stats_path == tmp_path / "vecnormalize.pkl"
