"""``rfc-gym view`` / ``rfc-gym data view`` / the CVAE ``.rrd`` writer / mp4 videos.

Recordings are read back with rerun's reader (tests/rrd.py) and compared with the
reference module's own forward kinematics (``ReferenceMotion.body_pos``) or with an independent
rollout of the same policy through SB3 directly.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from rfc_gym.cli import main
from rrd import by_step, has_footer, read_rrd, static_value_list

ENV_ID = "RFCHumanoid-Explicit-v0"
VIDEO_FRAMES = 10
SMALL_VIDEO = "160x128"  # px, multiples of 16: quick to render and encode


@pytest.fixture(scope="module")
def cartwheel(cmu_env):
    from rfc_gym.mocap.reference import load_reference

    return load_reference("cartwheel")


def gl_available() -> str | None:
    """None when an offscreen OpenGL context can be made here, else why not."""
    from rfc_gym.viz.video import OffscreenRenderer, VideoError, choose_gl_backend
    import mujoco

    try:
        backend = choose_gl_backend()
    except ValueError as exc:
        return str(exc)
    if backend == "glfw" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display for glfw"
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
    try:
        OffscreenRenderer(model, 32, 32).close()
    except VideoError as exc:
        return str(exc)
    return None


def need_video() -> None:
    pytest.importorskip("imageio_ffmpeg", reason="video extra not installed: pip install 'rfc_gym[video]'")
    pytest.importorskip("imageio", reason="video extra not installed: pip install 'rfc_gym[video]'")
    why = gl_available()
    if why is not None:
        pytest.skip(f"no OpenGL backend for offscreen rendering here: {why}")


def read_video(path: Path) -> list[np.ndarray]:
    import imageio

    with imageio.get_reader(path, format="FFMPEG") as reader:
        return [np.asarray(f) for f in reader]


# ------------------------------------------------------------------------------ data view


def test_data_view_records_every_reference_frame(tmp_path: Path, cartwheel, capsys) -> None:
    out = tmp_path / "clip.rrd"
    assert main(["data", "view", "cartwheel", "--out", str(out)]) == 0
    assert has_footer(out)
    assert [p.name for p in tmp_path.iterdir()] == ["clip.rrd"]  # no temporary left behind
    rows = read_rrd(out)
    bodies = by_step(rows, "world/ref/bodies", "Points3D:positions")
    capsules = by_step(rows, "world/ref/geoms/capsules", "Capsules3D:translations")
    assert sorted(bodies) == sorted(capsules) == list(range(cartwheel.num_frames))
    assert static_value_list(rows, "world/ref/bodies", "Points3D:labels") == list(cartwheel.body_names)
    # Body positions = the reference module's own forward kinematics (float32 on disk).
    for k in (0, cartwheel.num_frames // 2, cartwheel.num_frames - 1):
        np.testing.assert_allclose(bodies[k], cartwheel.body_pos[k], atol=1e-5)
    sim_time = {r["step"]: r["sim_time"] for r in rows["/world/ref/bodies"] if "step" in r}
    assert sim_time[30] == pytest.approx(30 / cartwheel.fps)
    assert "/world/ref/fixed/ground" in rows  # the floor, static
    assert f"wrote {cartwheel.num_frames} frames" in capsys.readouterr().out


def test_data_view_frame_window_and_errors(tmp_path: Path, cartwheel, capsys) -> None:
    out = tmp_path / "window.rrd"
    assert main(["data", "view", "cartwheel", "--out", str(out), "--start-frame", "50", "--max-frames", "7"]) == 0
    bodies = by_step(read_rrd(out), "world/ref/bodies", "Points3D:positions")
    assert sorted(bodies) == list(range(50, 57))  # step = clip frame index
    np.testing.assert_allclose(bodies[53], cartwheel.body_pos[53], atol=1e-5)
    assert main(["data", "view", "nosuchclip", "--out", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert "cartwheel" in err  # an unknown clip lists the valid names
    assert main(["data", "view", "cartwheel", "--out", str(tmp_path / "y.rrd"), "--start-frame", "9999"]) == 2
    assert "frames 0.." in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists() and not (tmp_path / "y.rrd").exists()


def test_spawn_without_display_says_so(tmp_path: Path, cmu_env, capsys, monkeypatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "spawn.rrd"
    assert main(["data", "view", "cartwheel", "--out", str(out), "--max-frames", "3", "--spawn"]) == 0
    err = capsys.readouterr().err
    assert "no display" in err and "DISPLAY" in err and str(out) in err
    assert sorted(by_step(read_rrd(out), "world/ref/bodies", "Points3D:positions")) == [0, 1, 2]


# ------------------------------------------------------------------------------ view (policy)


@pytest.fixture(scope="module")
def tiny_model(cmu_env, tmp_path_factory) -> Path:
    """A 64-step PPO on the real env, with VecNormalize statistics saved next to it."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import rfc_gym  # noqa: F401

    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("tiny")
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(ENV_ID, clip="cartwheel")]), norm_reward=False)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16]})
    model.learn(total_timesteps=64)
    path = folder / f"{ENV_ID}.zip"
    model.save(path)
    venv.save(folder / "vec_normalize.pkl")
    venv.close()
    return path


def independent_rollout(model_path: Path, steps: int, start_frame: int, seed: int) -> list[dict]:
    """The same policy run through SB3 directly: PPO.load, the pickled VecNormalize, mean actions."""
    from stable_baselines3 import PPO

    model = PPO.load(model_path, device="cpu")
    with open(model_path.parent / "vec_normalize.pkl", "rb") as fh:
        stats = pickle.load(fh)
    env = gym.make(ENV_ID, clip="cartwheel")
    obs, _ = env.reset(seed=seed, options={"start_frame": start_frame})
    infos = []
    for _ in range(steps):
        normed = np.clip((obs - stats.obs_rms.mean) / np.sqrt(stats.obs_rms.var + stats.epsilon),
                         -stats.clip_obs, stats.clip_obs)
        action, _ = model.predict(normed.astype(np.float32), deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        infos.append(info)
        if term or trunc:
            break
    env.close()
    return infos


def test_view_records_policy_with_residual_arrows(tmp_path: Path, tiny_model: Path, capsys) -> None:
    out = tmp_path / "run.rrd"
    steps = 8
    rc = main(["view", str(tiny_model), "--clip", "cartwheel", "--out", str(out), "--episodes", "2",
               "--start-frame", "5", "--max-steps", str(steps), "--seed", "3"])
    assert rc == 0, capsys.readouterr().err
    assert has_footer(out)
    rows = read_rrd(out)
    fvec = by_step(rows, "world/residual/force", "Arrows3D:vectors")
    forig = by_step(rows, "world/residual/force", "Arrows3D:origins")
    tvec = by_step(rows, "world/residual/torque", "Arrows3D:vectors")
    fmag = by_step(rows, "scalars/residual/force", "Scalars:scalars")
    from rfc_gym.viz import rerun_log as rl

    expected = independent_rollout(tiny_model, steps, start_frame=5, seed=3)
    n = len(expected)
    first_episode = list(range(n + 1))  # the reset state, then one state per step
    assert sorted(fvec)[: n + 1] == first_episode
    assert len(fvec) == 2 * (n + 1)  # two episodes, the second continues the step timeline
    env = gym.make(ENV_ID, clip="cartwheel")
    nb = len(env.unwrapped.residual_body_names)
    assert static_value_list(rows, "scalars/residual/force", "SeriesLines:names") == env.unwrapped.residual_body_names
    env.close()
    assert len(fvec[0]) == 0  # no residual at the reset state
    for k, info in enumerate(expected, start=1):
        assert fvec[k].shape == (nb, 3)
        np.testing.assert_allclose(fvec[k] / rl.DEFAULT_FORCE_SCALE, info["residual_force"], rtol=1e-4, atol=1e-2)
        np.testing.assert_allclose(tvec[k] / rl.DEFAULT_TORQUE_SCALE, info["residual_torque"], rtol=1e-4, atol=1e-2)
        np.testing.assert_allclose(forig[k], info["residual_point"], atol=1e-5)
        np.testing.assert_allclose(fmag[k], np.linalg.norm(info["residual_force"], axis=1), rtol=1e-6, atol=1e-6)
    assert max(np.abs(fvec[k]).max() for k in range(1, n + 1)) > 0  # the arrows are not all empty
    assert "/world/ref/geoms/capsules" in rows and "/world/sim/geoms/capsules" in rows
    printed = capsys.readouterr().out
    assert "episode 0: from frame 5" in printed and "episode 1" in printed


def test_view_rejects_bad_inputs(tmp_path: Path, tiny_model: Path, capsys) -> None:
    out = tmp_path / "bad.rrd"
    assert main(["view", str(tiny_model), "--clip", "cartwheel", "--out", str(out), "--start-frame", "100000"]) == 2
    assert "--start-frame" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "missing.zip"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not out.exists()


# ------------------------------------------------------------------------------ CVAE samples


def test_cvae_samples_rrd_writer(tmp_path: Path, cartwheel) -> None:
    from rfc_gym.cli.cvae_cmd import SAMPLE_WRITERS, SampleSet, write_samples

    assert ".rrd" in SAMPLE_WRITERS
    p, f, start = 4, 6, 20
    window = cartwheel.qpos[start:start + p + f]
    # Two "samples": the clip itself, and the clip 10 frames later (known poses).
    later = cartwheel.qpos[start + 10:start + 10 + p + f]
    samples = SampleSet(clip="cartwheel", start=start, fps=cartwheel.fps, past_qpos=window[:p],
                        qpos=np.stack([window, later]), future_x=np.zeros((2, f, 3)), reference_qpos=window)
    out = tmp_path / "samples.rrd"
    write_samples(out, samples)
    rows = read_rrd(out)
    s0 = by_step(rows, "world/samples/0/bodies", "Points3D:positions")
    s1 = by_step(rows, "world/samples/1/bodies", "Points3D:positions")
    ref = by_step(rows, "world/ref/bodies", "Points3D:positions")
    assert sorted(s0) == sorted(s1) == sorted(ref) == list(range(start, start + p + f))
    for k in (start, start + p + f - 1):
        np.testing.assert_allclose(s0[k], cartwheel.body_pos[k], atol=1e-5)
        np.testing.assert_allclose(s1[k], cartwheel.body_pos[k + 10], atol=1e-5)
        np.testing.assert_allclose(ref[k], cartwheel.body_pos[k], atol=1e-5)
    assert static_value_list(rows, "world/samples", "past_frames") == [p]


def test_cvae_samples_mp4_writer(tmp_path: Path, cartwheel) -> None:
    """Each sample's p + f frames in turn, with the clip as the ghost: the two samples' observed
    frames (the same clip frames) look alike below the caption; their proposals (sample 0: the
    clip itself, sample 1: the clip 10 frames later) do not."""
    need_video()
    from rfc_gym.cli.cvae_cmd import SAMPLE_WRITERS, SampleSet, write_samples

    assert ".mp4" in SAMPLE_WRITERS
    p, f, start = 4, 6, 20
    window = cartwheel.qpos[start:start + p + f]
    later = np.concatenate([window[:p], cartwheel.qpos[start + p + 10:start + p + 10 + f]])
    samples = SampleSet(clip="cartwheel", start=start, fps=cartwheel.fps, past_qpos=window[:p],
                        qpos=np.stack([window, later]), future_x=np.zeros((2, f, 3)), reference_qpos=window)
    out = tmp_path / "samples.mp4"
    write_samples(out, samples)
    frames = read_video(out)
    assert len(frames) == 2 * (p + f) and frames[0].shape == (480, 640, 3)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["samples.mp4"]  # no temporaries

    def body(k: int) -> np.ndarray:  # below the caption
        return frames[k][160:].astype(int)

    # Sample 0 observed frame p-1 vs sample 1 observed frame p-1: same pose, same colour.
    same = np.abs(body(p - 1) - body(p + f + p - 1)).mean()
    # Sample 0 proposed frame p+2 (on the clip, its own colour) vs sample 1's (10 frames later).
    apart = np.abs(body(p + 2) - body(p + f + p + 2)).mean()
    assert same < 3.0 and apart > 10 * same  # same: H.264's noise only (measured 1.5 against 33)


# ------------------------------------------------------------------------------ video


def test_unknown_gl_backend_is_named() -> None:
    from rfc_gym.viz.video import choose_gl_backend

    with pytest.raises(ValueError, match="egl, osmesa, glfw"):
        choose_gl_backend("directx")


@pytest.mark.slow
def test_missing_gl_backend_error_names_the_fix(tmp_path: Path) -> None:
    """OSMesa in a fresh process: it renders where libOSMesa is installed, else says what to install."""
    script = textwrap.dedent("""
        import mujoco
        from rfc_gym.viz.video import OffscreenRenderer, VideoError
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
        try:
            with OffscreenRenderer(model, 32, 32, backend="osmesa") as r:
                data = mujoco.MjData(model)
                mujoco.mj_kinematics(model, data)
                print("RENDERED", r.render(data).shape)
        except VideoError as exc:
            print("ERROR", exc)
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "MUJOCO_GL")}
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    if "RENDERED" in proc.stdout:
        assert "(32, 32, 3)" in proc.stdout
    else:
        assert "ERROR" in proc.stdout and "apt-get install -y libosmesa6" in proc.stdout
        assert "MUJOCO_GL=egl" in proc.stdout  # and the alternatives


@pytest.mark.slow
def test_cli_with_unusable_mujoco_gl_names_the_fix(tmp_path: Path, cmu_env) -> None:
    """MUJOCO_GL=osmesa: works where libOSMesa is installed; else a one-line error, no traceback."""
    import ctypes.util

    out = tmp_path / "clip.rrd"
    env = {**os.environ, "MUJOCO_GL": "osmesa"}
    env.pop("PYOPENGL_PLATFORM", None)
    cli = "import sys; from rfc_gym.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run([sys.executable, "-c", cli, "data", "view", "cartwheel", "--out", str(out),
                           "--max-frames", "2"], capture_output=True, text=True, timeout=120, env=env)
    if ctypes.util.find_library("OSMesa") is not None:
        assert proc.returncode == 0, proc.stderr
    else:
        assert proc.returncode == 2
        assert "libosmesa6" in proc.stderr and "Traceback" not in proc.stderr
        assert not out.exists()


def test_data_view_video_has_one_frame_per_reference_frame(tmp_path: Path, cartwheel) -> None:
    need_video()
    out, video = tmp_path / "clip.rrd", tmp_path / "clip.mp4"
    assert main(["data", "view", "cartwheel", "--out", str(out), "--video", str(video),
                 "--max-frames", str(VIDEO_FRAMES), "--video-size", SMALL_VIDEO]) == 0
    frames = read_video(video)
    assert len(frames) == VIDEO_FRAMES
    assert frames[0].shape == (128, 160, 3)
    # The humanoid moves: the first and last frames differ; something besides the sky is drawn.
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5
    assert frames[0].std() > 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4", "clip.rrd"]  # no temporaries


def test_view_video_matches_recorded_states(tmp_path: Path, tiny_model: Path) -> None:
    need_video()
    out, video = tmp_path / "run.rrd", tmp_path / "run.mp4"
    assert main(["view", str(tiny_model), "--clip", "cartwheel", "--out", str(out), "--video", str(video),
                 "--max-steps", str(VIDEO_FRAMES - 1), "--video-size", SMALL_VIDEO]) == 0
    states = by_step(read_rrd(out), "world/sim/bodies", "Points3D:positions")
    frames = read_video(video)
    assert len(frames) == len(states)  # one frame per state: the reset, then each step
    assert 2 <= len(frames) <= VIDEO_FRAMES
