"""Run folders under hostile conditions: one writer per folder (a second training is
refused naming the first, a killed holder's lock is recovered), temporary files of a killed write
removed on resume, TensorBoard without repeated steps after a resume, damaged manifests and
statistics refused with the file named, a warning for a run dominated by unstable steps, and
``eval --clip`` on another clip naming the training clip.

Runs are tiny (2 envs × 16 steps = 32 samples per iteration, DummyVecEnv), a few seconds each.
The "other process" is a real second Python process (``subprocess``), killed with SIGKILL.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

import rfc_gym.cli  # noqa: E402
from rfc_gym.sb3.checkpoint import MANIFEST_NAME, CheckpointError  # noqa: E402
from rfc_gym.sb3.run_lock import LOCK_NAME, RunLockedError, lock_holder, run_lock  # noqa: E402
from rfc_gym.sb3.train import train  # noqa: E402
from conftest import copy_run, tiny_train_config as tiny  # noqa: E402

ENV_ID = "RFCHumanoid-Implicit-v0"
PER_ITER = 32

pytestmark = pytest.mark.usefixtures("cmu_env")




@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, cmu_env) -> Path:
    out = tmp_path_factory.mktemp("lockrun") / "run"
    train(tiny(out, timesteps=PER_ITER))
    return out




def _python(code: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)


def _hold_lock(run: Path) -> subprocess.Popen:
    """A second process that takes the run's lock, says so, and sleeps (until killed)."""
    proc = _python(
        "import sys, time\n"
        "from rfc_gym.sb3.run_lock import run_lock\n"
        f"with run_lock({str(run)!r}):\n"
        "    print('locked', flush=True)\n"
        "    time.sleep(600)\n"
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_second_training_is_refused_then_a_killed_holders_lock_is_recovered(tmp_path, capsys):
    run = tmp_path / "run"
    holder = _hold_lock(run)
    try:
        t0 = time.perf_counter()
        with pytest.raises(RunLockedError) as info:
            train(tiny(run, timesteps=PER_ITER))
        assert time.perf_counter() - t0 < 5.0  # refused at once, not after building the envs
        msg = str(info.value)
        assert f"process {holder.pid} on host" in msg and "another --out" in msg and str(run / LOCK_NAME) in msg
        rc = rfc_gym.cli.main(["train", "--env", ENV_ID, "--clip", "cartwheel", "--out", str(run), "--n-envs", "2",
                               "--n-steps", "16", "--batch-size", "32", "--timesteps", "32", "--no-progress",
                               "--quiet", "--vec-env", "dummy"])
        assert rc == 2 and f"process {holder.pid}" in capsys.readouterr().err
        assert not (run / MANIFEST_NAME).exists()  # the refused runs wrote nothing
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    # The holder died without releasing anything: its details are still in the file, stale.
    assert lock_holder(run)["pid"] == holder.pid
    result = train(tiny(run, timesteps=PER_ITER))
    assert result.checkpoint.num_timesteps == PER_ITER
    assert (run / LOCK_NAME).read_text() == ""  # released: emptied, not deleted


def test_lock_excludes_a_second_holder_in_the_same_process(tmp_path):
    with run_lock(tmp_path / "r") as path:
        assert json.loads(path.read_text())["pid"] == os.getpid()
        with pytest.raises(RunLockedError, match=f"process {os.getpid()}"):
            with run_lock(tmp_path / "r"):
                pass
    with run_lock(tmp_path / "r"):  # free again
        pass


def test_resume_removes_temp_files_of_a_killed_write(finished_run, tmp_path):
    """Issue case: a SIGKILL during a checkpoint write left .…tmp files that pruning never removed.
    The leftover here is real: a process writing through rfc_gym._atomic kills itself mid-write."""
    run = copy_run(finished_run, tmp_path)
    ckpt = run / "checkpoints"
    proc = _python(
        "import os, signal\n"
        "from rfc_gym._atomic import atomic_path\n"
        f"with atomic_path({str(ckpt / 'model_it000002.zip')!r}) as tmp:\n"
        "    tmp.write_bytes(b'half a model')\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc.wait()
    leftovers = [p for p in ckpt.iterdir() if p.name.endswith(".tmp")]
    assert len(leftovers) == 1 and leftovers[0].name.startswith(".model_it000002.zip.")
    train(tiny(run, timesteps=2 * PER_ITER, resume=True))
    assert not [p for p in ckpt.iterdir() if p.name.endswith(".tmp")]
    assert sorted(p.name for p in ckpt.iterdir()) == [
        "model_it000001.zip", "model_it000002.zip", "vec_normalize_it000001.pkl", "vec_normalize_it000002.pkl",
    ]


class KillAtRolloutStart(BaseCallback):
    """Raises at the first rollout start at or after ``samples``: the run "dies" after it logged
    the iteration ending there to TensorBoard but before that iteration was checkpointed."""

    def __init__(self, samples: int):
        super().__init__()
        self.samples = samples

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self.samples:
            raise KeyboardInterrupt


def test_tensorboard_shows_no_step_twice_after_a_resume(tmp_path):
    """Issue case: after a resume TensorBoard showed the resume step twice. Checkpoints every 2
    iterations; killed after iteration 3 was logged (step 96) but only iteration 2 (step 64) saved."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(tiny(run, timesteps=8 * PER_ITER, checkpoint_every=2, tensorboard=True,
                   extra_callbacks=[KillAtRolloutStart(3 * PER_ITER)]))
    assert json.loads((run / MANIFEST_NAME).read_text())["num_timesteps"] == 2 * PER_ITER
    train(tiny(run, timesteps=5 * PER_ITER, checkpoint_every=2, tensorboard=True, resume=True))
    acc = EventAccumulator(str(run / "tensorboard" / "PPO_1"))
    acc.Reload()
    steps = [e.step for e in acc.Scalars("rollout/ep_len_mean")]
    assert steps == [PER_ITER * k for k in range(1, 6)]  # 32 … 160, each once


def test_resumed_event_file_sorts_after_the_killed_runs(tmp_path):
    """TensorBoard loads event files in name order; a name's counter compares as text ("10" before
    "9"), so a file opened in the same second as the killed run's must wait for the next second."""
    import time

    from rfc_gym.sb3.callbacks import _wait_past_event_files

    now = int(time.time())
    (tmp_path / f"events.out.tfevents.{now:010d}.host.1.9").write_bytes(b"")
    _wait_past_event_files(str(tmp_path))
    later = f"events.out.tfevents.{int(time.time()):010d}.host.1.10"
    assert sorted([later, f"events.out.tfevents.{now:010d}.host.1.9"])[-1] == later


def _rewrite_manifest(run: Path, edit) -> None:
    path = run / MANIFEST_NAME
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m))


def test_manifest_with_fields_deleted(finished_run, tmp_path, capsys):
    """Issue case: a manifest with fields deleted gave "rfc-gym: error: 'n_envs'"."""
    run = copy_run(finished_run, tmp_path)
    _rewrite_manifest(run, lambda m: (m.pop("n_envs"), m.pop("obs_shape")))
    with pytest.raises(CheckpointError, match=r"checkpoint.json lacks n_envs, obs_shape"):
        train(tiny(run, resume=True))
    rc = rfc_gym.cli.main(["eval", str(run), "--episodes", "1"])
    assert rc == 2 and "lacks n_envs, obs_shape" in capsys.readouterr().err


def test_garbage_statistics_with_a_matching_hash(finished_run, tmp_path, capsys):
    """Issue case: --resume with a garbage statistics pickle whose hash matches → UnpicklingError."""
    run = copy_run(finished_run, tmp_path)
    m = json.loads((run / MANIFEST_NAME).read_text())
    stats = run / m["files"]["vec_normalize"]["path"]
    stats.write_bytes(b"\x80\x04 this is not a pickle")
    digest = hashlib.sha256(stats.read_bytes()).hexdigest()
    _rewrite_manifest(run, lambda m: m["files"]["vec_normalize"].update(sha256=digest))
    with pytest.raises(CheckpointError, match="cannot read VecNormalize statistics .*damaged"):
        train(tiny(run, timesteps=2 * PER_ITER, resume=True))
    rc = rfc_gym.cli.main(["train", "--env", ENV_ID, "--clip", "cartwheel", "--out", str(run), "--resume",
                           "--vec-env", "dummy", "--no-progress", "--quiet", "--timesteps", "64"])
    err = capsys.readouterr().err
    assert rc == 2 and str(stats) in err and "Traceback" not in err


def test_run_dominated_by_unstable_steps_warns(tmp_path, monkeypatch):
    """Issue case: training with every step unstable (residual_scale=1e9) exited 0 after 2 047
    MuJoCo warnings without a word from rfc_gym."""
    monkeypatch.chdir(tmp_path)  # nothing may land in the working folder (MuJoCo's MUJOCO_LOG.TXT)
    with pytest.warns(RuntimeWarning, match=r"32 of the 32 steps .* were unstable \(100 %") as record:
        train(tiny(tmp_path / "run", timesteps=2 * PER_ITER, env_kwargs={"residual_scale": 1e9}))
    # Once per run (the envs' per-episode SimulationWarnings aside).
    rollout = [w for w in record if w.category is RuntimeWarning and "unstable" in str(w.message)]
    assert len(rollout) == 1 and "residual_scale" in str(rollout[0].message)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a normal run stays silent
        train(tiny(tmp_path / "ok", timesteps=PER_ITER))


def test_eval_on_another_clip_names_the_training_clip(finished_run, capsys):
    """Issue case: eval --clip jump_kick on a cartwheel run did not mention the training clip."""
    rc = rfc_gym.cli.main(["eval", str(finished_run), "--clip", "jump_kick", "--episodes", "1", "--json"])
    captured = capsys.readouterr()
    assert rc == 0
    assert "trained on clip 'cartwheel'" in captured.err and "'jump_kick'" in captured.err
    report = json.loads(captured.out)
    assert report["clip"] == "jump_kick" and report["training_clip"] == "cartwheel"
