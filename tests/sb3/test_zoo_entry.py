"""RL Zoo parity: enjoy and record_video on a real (tiny) Zoo run, headless; the YAML's TensorBoard
callback; the ``-optimize`` sampler that keeps RFCPolicy's network; the ``zoo`` extra."""

from __future__ import annotations

import configparser
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ZOO_ENV_ID

REPO = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.slow, pytest.mark.filterwarnings("ignore::DeprecationWarning")]  # RL Zoo runs


def run(args: list[str], cwd: Path, extra_env: dict[str, str] | None = None, drop: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", **(extra_env or {})}
    for key in drop:
        env.pop(key, None)
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_zoo_extra_has_what_the_entry_points_import() -> None:
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    zoo = {line.split(">")[0].split("=")[0].strip() for line in cfg["options.extras_require"]["zoo"].split("\n") if line.strip()}
    # enjoy imports huggingface_sb3 (→ requests), -optimize writes its report with pandas,
    # record_video encodes through moviepy.
    assert {"rl_zoo3", "requests", "pandas", "moviepy"} <= zoo


def test_enjoy_headless(zoo_run: Path) -> None:
    logs = zoo_run.parent.parent
    base = ["-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", ZOO_ENV_ID, "--gym-packages", "rfc_gym", "-f", str(logs), "-n", "20"]
    proc = run([*base, "--no-render"], cwd=logs)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Loading" in proc.stdout
    # Rendering on a machine without a display: the env says what to do instead.
    proc = run(base, cwd=logs, drop=("DISPLAY", "WAYLAND_DISPLAY"))
    assert proc.returncode != 0
    assert "needs a display" in proc.stderr and "--no-render" in proc.stderr


def test_record_video_headless(zoo_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("moviepy", reason="rl_zoo3.record_video needs moviepy (pip install 'rfc_gym[zoo]')")
    imageio = pytest.importorskip("imageio")
    from envs.test_render import gl_problem  # tests/ is on the path (setup.cfg)

    why = gl_problem()
    if why is not None:
        pytest.skip(f"no OpenGL backend for offscreen rendering here: {why}")
    logs = zoo_run.parent.parent
    out = tmp_path / "videos"
    proc = run(["-m", "rfc_gym.zoo", "record_video", "--algo", "ppo", "--env", ZOO_ENV_ID, "-f", str(logs),
                "-n", "12", "-o", str(out)], cwd=logs, extra_env={"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    assert proc.returncode == 0, proc.stderr[-3000:]
    (video,) = out.glob("*.mp4")
    with imageio.get_reader(video, format="FFMPEG") as reader:
        frames = [reader.get_data(i) for i in range(3)]
    assert frames[0].ndim == 3 and frames[0].std() > 10


def test_zoo_script_runner_usage() -> None:
    proc = run(["-m", "rfc_gym.zoo", "nonsense"], cwd=REPO)
    assert proc.returncode != 0 and "record_video" in proc.stderr


def test_zoo_run_logs_the_rfc_scalars(zoo_run: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = (zoo_run.parent.parent / "tb").rglob("events.out.tfevents.*")
    acc = EventAccumulator(str(events))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"rfc/reward_pose", "rfc/reward_residual", "rfc/residual_force_n", "rfc/residual_torque_nm"} <= tags
    force = [e.value for e in acc.Scalars("rfc/residual_force_n")]
    assert force and all(v > 0 for v in force)


def test_optimize_sampler_keeps_rfcpolicy_network() -> None:
    optuna = pytest.importorskip("optuna")
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER, sample_ppo_params

    params = {"batch_size_pow": 6, "n_steps_pow": 8, "one_minus_gamma": 0.02, "one_minus_gae_lambda": 0.05,
              "learning_rate": 3e-4, "ent_coef": 1e-6, "clip_range": 0.2, "n_epochs": 10, "max_grad_norm": 0.5,
              "net_arch": "tiny", "activation_fn": "tanh"}
    zoo_own = sample_ppo_params(optuna.trial.FixedTrial(params), 6, 1, {})
    assert "policy_kwargs" in zoo_own  # RL Zoo's sampler replaces the network (what we undo)
    import rfc_gym.sb3.zoo_sampler as zs

    assert HYPERPARAMS_SAMPLER["ppo"] is zs.sample_rfc_ppo_params
    ours = HYPERPARAMS_SAMPLER["ppo"](optuna.trial.FixedTrial(params), 6, 1, {})
    assert "policy_kwargs" not in ours and "net_arch" not in ours
    assert ours["learning_rate"] == zoo_own["learning_rate"] and ours["n_steps"] == zoo_own["n_steps"]
