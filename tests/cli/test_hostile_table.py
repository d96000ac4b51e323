"""Hostile input as a table: each row a case a hostile user tries, and the one-line error (its
key words) or the right result it must end in. Loading rows use the shipped models' files
(their step counts are the manifests' ``num_timesteps``); env rows name every bound; the CVAE
rows use the tiny synthetic run of tests/kinematic/test_cvae.py. Longer runs (training, RL Zoo) are in
tests/sb3/test_loaders.py and tests/cli/test_hostile_input.py.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import shutil
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import rfc_gym  # noqa: E402, F401
from rfc_gym.cli import main  # noqa: E402
from rfc_gym.sb3.checkpoint import CheckpointError  # noqa: E402
from rfc_gym.sb3.loading import PairingError, load_policy  # noqa: E402

MODELS = Path(__file__).resolve().parents[2] / "models"
IMPLICIT, EXPLICIT, NORESIDUAL = "RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0", "RFCHumanoid-NoResidual-v0"

pytestmark = pytest.mark.usefixtures("cmu_env")


def _sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _shipped_copy(tmp_path: Path, name: str = "cartwheel-implicit") -> Path:
    copy = tmp_path / name
    shutil.copytree(MODELS / name, copy)
    return copy


def _edit_manifest(folder: Path, edit) -> None:
    path = folder / "manifest.json"
    manifest = json.loads(path.read_text())
    path.write_text(json.dumps(edit(manifest)))


def _write_stats(src: Path, dst: Path, edit) -> None:
    with open(src, "rb") as fh:
        stats = pickle.load(fh)
    edit(stats)
    # VecNormalize's __getstate__ drops what an unpickled copy no longer has.
    for name, value in (("venv", None), ("class_attributes", {}), ("returns", np.zeros(stats.num_envs))):
        stats.__dict__.setdefault(name, value)
    with open(dst, "wb") as fh:
        pickle.dump(stats, fh)


def _rehash(folder: Path) -> None:
    """Rewrite the manifest's hashes to the files now in the folder (a hostile copy's move)."""
    def edit(m):
        for entry in m["files"].values():
            entry["sha256"] = _sha(folder / entry["path"])
        return m

    _edit_manifest(folder, edit)


# ------------------------------------------------------------------------------ statistics of another moment


def _steps(name: str = "cartwheel-implicit") -> int:
    """The shipped model's training steps, as its manifest records them."""
    return int(json.loads((MODELS / name / "manifest.json").read_text())["num_timesteps"])


def test_shipped_copy_with_another_models_statistics_is_refused(tmp_path: Path) -> None:
    copy = _shipped_copy(tmp_path)
    shutil.copyfile(MODELS / "backflip-implicit" / "vecnormalize.pkl", copy / "vecnormalize.pkl")
    _rehash(copy)
    # backflip-implicit's statistics saw its steps, more than cartwheel-implicit's model made.
    theirs, ours = _steps("backflip-implicit"), _steps()
    assert theirs > ours
    with pytest.raises(PairingError, match=rf"not from the same moment.*{theirs} env steps, the model {ours} steps.*newer"):
        load_policy(copy)
    assert main(["eval", str(copy), "--episodes", "1"]) == 2


@pytest.mark.parametrize("layout", ["shipped", "bare"])
def test_statistics_of_the_next_iteration_are_refused(tmp_path: Path, layout: str) -> None:
    copy = _shipped_copy(tmp_path)
    # One more iteration (50 envs × 1000 steps) counted: newer than the model.
    _write_stats(copy / "vecnormalize.pkl", copy / "vecnormalize.pkl", lambda s: setattr(s.ret_rms, "count", s.ret_rms.count + 50_000))
    words = f"{_steps() + 50_000} env steps, the model {_steps()} steps"
    if layout == "shipped":
        _rehash(copy)
        with pytest.raises(PairingError, match=words):
            load_policy(copy)
    else:
        with pytest.raises(PairingError, match=words):
            load_policy(copy / "model.zip", env_id=IMPLICIT, vec_normalize=copy / "vecnormalize.pkl")


def test_a_pair_resumed_many_times_is_accepted(tmp_path: Path) -> None:
    """Each learn() call adds num_envs observations at its reset: 40 resumes of 50 envs."""
    copy = _shipped_copy(tmp_path)
    _write_stats(copy / "vecnormalize.pkl", tmp_path / "resumed.pkl", lambda s: setattr(s.obs_rms, "count", s.obs_rms.count + 40 * 50))
    policy = load_policy(copy / "model.zip", env_id=IMPLICIT, vec_normalize=tmp_path / "resumed.pkl")
    assert policy.model.num_timesteps == _steps() and policy.stats_path == tmp_path / "resumed.pkl"


def test_loading_reads_each_file_once(tmp_path: Path, monkeypatch) -> None:
    """What is checked is what loads: the model and statistics files are each read once."""
    copy = _shipped_copy(tmp_path)
    reads: list[str] = []
    read_bytes, real_open = Path.read_bytes, open

    def counting_read_bytes(self):
        reads.append(Path(self).name)
        return read_bytes(self)

    def counting_open(file, *args, **kwargs):
        if isinstance(file, (str, os.PathLike)) and Path(file).parent == copy:
            reads.append(Path(file).name)
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(Path, "read_bytes", counting_read_bytes)
    monkeypatch.setattr("builtins.open", counting_open)
    load_policy(copy)
    assert sorted(r for r in reads if r in ("model.zip", "vecnormalize.pkl")) == ["model.zip", "vecnormalize.pkl"]


def test_non_finite_statistics_give_one_line(tmp_path: Path) -> None:
    copy = _shipped_copy(tmp_path)
    _write_stats(copy / "vecnormalize.pkl", copy / "vecnormalize.pkl", lambda s: s.obs_rms.mean.__setitem__(0, np.nan))
    _rehash(copy)
    with pytest.raises(PairingError, match="non-finite") as err:
        load_policy(copy)
    assert "\n" not in str(err.value)


# ------------------------------------------------------------------------------ shipped manifests

MANIFEST_CASES = {
    "a list": (lambda m: [], "holds a JSON list"),
    "null": (lambda m: None, "holds a JSON NoneType"),
    "a number": (lambda m: 3, "holds a JSON int"),
    "files as a list": (lambda m: {**m, "files": []}, r"files \(list\)"),
    "format 2": (lambda m: {**m, "format": 2}, "manifest format 2"),
    "an unknown env id": (lambda m: {**m, "env_id": "Humanoid-v5"}, "not an rfc_gym env"),
    "a null clip": (lambda m: {**m, "clip": None}, r"clip \(NoneType\)"),
    "no statistics entry": (lambda m: {**m, "files": {"model": m["files"]["model"]}}, "names no observation statistics"),
    "no model entry": (lambda m: {**m, "files": {}}, "names no model file"),
}


@pytest.mark.parametrize("case", list(MANIFEST_CASES))
def test_shipped_manifest_is_validated(tmp_path: Path, case: str) -> None:
    edit, message = MANIFEST_CASES[case]
    copy = _shipped_copy(tmp_path)
    _edit_manifest(copy, edit)
    with pytest.raises(CheckpointError, match=message) as err:
        rfc_gym.models.load(copy)
    assert "\n" not in str(err.value)


def test_models_load_refuses_an_action_space_of_another_shape(tmp_path: Path) -> None:
    copy = _shipped_copy(tmp_path, "cartwheel-explicit")
    _edit_manifest(copy, lambda m: {**m, "env_kwargs": {**m["env_kwargs"], "residual_bodies": ["root"]}})
    # 52 hinge targets + 5 bodies × 9 trained; the env now has 52 + 1 × 9.
    with pytest.raises(ValueError, match=r"expects actions of shape \(97,\), the env .* has \(61,\)"):
        rfc_gym.models.load(copy)


# ------------------------------------------------------------------------------ rfc-gym eval


@pytest.mark.parametrize("args, words", [
    (["--env-kwarg", "clip=backflip"], "--clip NAME"),
    (["--seed", "-1"], r"seed must be an integer in \[0, 4294967294\]"),
], ids=["clip as an env kwarg", "negative seed"])
def test_eval_refuses(args: list[str], words: str, capsys) -> None:
    assert main(["eval", str(MODELS / "cartwheel-implicit"), "--episodes", "1", "--json", *args]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and __import__("re").search(words, err), err


# ------------------------------------------------------------------------------ env kwargs and their bounds


@pytest.mark.parametrize("kwargs, words", [
    ({"frame_skip": 10**9}, r"frame_skip must be 15"),
    ({"frame_skip": 1000}, r"frame_skip must be 15.*30 Hz reference by one frame"),
    ({"frame_skip": 10**22}, r"frame_skip must be 15"),
    ({"frame_skip": 14}, r"frame_skip must be 15"),
    ({"residual_bound": 1e39}, r"residual_bound must be a finite number in \(0, 10000\]"),
    ({"residual_bound": 10001.0}, r"residual_bound must be a finite number in \(0, 10000\]"),
    ({"residual_bodies": {"root", "lfoot"}}, r"residual_bodies must be a list"),
    ({"residual_bodies": ["root", "root"]}, r"names root more than once"),
    ({"width": 0}, r"width must be an integer in \[1, 1920\]"),
    ({"height": 0}, r"height must be an integer in \[1, 1080\]"),
    ({"width": 1921}, r"width must be an integer in \[1, 1920\]"),
])
def test_env_bounds(kwargs: dict, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        gym.make(EXPLICIT, clip="cartwheel", **kwargs)


def test_the_bounds_themselves_are_accepted() -> None:
    env = gym.make(IMPLICIT, clip="cartwheel", frame_skip=15, residual_bound=1e4, width=1920, height=1080)
    assert np.isfinite(env.action_space.high).all() and env.unwrapped.dt == pytest.approx(1 / 30)


def test_explicit_bounds_follow_each_bodys_mass_and_size() -> None:
    env = gym.make(EXPLICIT, clip="cartwheel").unwrapped
    m = env.model
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in env.residual_body_names]
    high = env.action_space.high[env.num_joint_actions:].reshape(len(ids), 9).astype(float)
    for j, body in enumerate(ids):
        share = m.body_mass[body] / m.body_mass[ids[0]]  # the root is the first residual body
        np.testing.assert_allclose(high[j, 3:], share, rtol=1e-6)
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]
        reach = max(math.dist(m.geom_pos[g], (0, 0, 0)) + m.geom_rbound[g] for g in geoms)
        np.testing.assert_allclose(high[j, :3], min(1.0, reach), rtol=1e-6)
    assert high[0, 3] == 1.0 and 0.05 < high[-1, 3] < 0.15  # a ~0.7 kg hand against a ~7 kg root


@pytest.mark.parametrize("env_id", [IMPLICIT, EXPLICIT, NORESIDUAL])
def test_uniform_random_actions_keep_the_simulation_stable(env_id: str) -> None:
    env = gym.make(env_id, clip="cartwheel")
    env.action_space.seed(0)
    env.reset(seed=0)
    unstable, steps = 0, 600
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(steps):
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            unstable += bool(info["unstable"])
            if terminated or truncated:
                env.reset()
    assert unstable <= 0.05 * steps, f"{env_id}: {unstable} of {steps} steps unstable"


# ------------------------------------------------------------------------------ MuJoCo's warnings


def test_mujoco_warnings_reach_python_once_per_episode(tmp_path: Path, monkeypatch, capfd) -> None:
    monkeypatch.chdir(tmp_path)
    env = gym.make(IMPLICIT, clip="cartwheel", residual_scale=1e9, start_frame=0)
    action = env.action_space.high.copy()
    episodes = 3
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k in range(episodes):
            env.reset(seed=k)
            _, _, terminated, _, info = env.step(action)
            assert terminated and info["unstable"]
            assert any("Nan, Inf or huge value" in text for text in info["mujoco_warnings"])
    mine = [w for w in caught if issubclass(w.category, rfc_gym.envs.simulation.SimulationWarning)]
    assert len(mine) == episodes and "RFCHumanoid-Implicit-v0" in str(mine[0].message)
    out, err = capfd.readouterr()
    assert "WARNING" not in out + err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


# ------------------------------------------------------------------------------ the CVAE


@pytest.fixture(scope="module")
def cvae_run(tmp_path_factory) -> Path:
    from kinematic.test_cvae import TINY, _synthetic_clip  # tests/ is on the path (setup.cfg)

    from rfc_gym.kinematic.train import train_cvae

    out = tmp_path_factory.mktemp("cvae")
    train_cvae({"synthetic": _synthetic_clip()}, out, epochs=1, windows_per_epoch=16, batch_size=16, p=4, f=6,
               heldout_fraction=0.0, **TINY)
    return out


def _edit_cvae(run: Path, tmp_path: Path, edit) -> Path:
    import torch

    ckpt = torch.load(run / "cvae.pt", map_location="cpu", weights_only=True)
    edit(ckpt["model"])
    torch.save(ckpt, tmp_path / "cvae.pt")
    return tmp_path / "cvae.pt"


@pytest.mark.parametrize("edit, words", [
    (lambda sd: next(v for k, v in sd.items() if k.endswith("weight")).fill_(float("nan")), "non-finite"),
    (lambda sd: sd["std"].zero_(), "std has entries below 0.001"),
], ids=["NaN weights", "zero std"])
def test_cvae_garbage_checkpoint_is_refused(cvae_run: Path, tmp_path: Path, edit, words: str) -> None:
    from rfc_gym.kinematic.train import CheckpointError as CVAECheckpointError
    from rfc_gym.kinematic.train import load_cvae

    with pytest.raises(CVAECheckpointError, match=words):
        load_cvae(_edit_cvae(cvae_run, tmp_path, edit))


@pytest.mark.parametrize("out, epochs, words", [
    ("DIR", 0, "epochs must be an integer ≥ 1"),
    ("DIR", -5, "epochs must be an integer ≥ 1"),
    ("", 1, "empty path"),
    ("FILE", 1, "is a file"),
], ids=["epochs 0", "epochs -5", "out empty", "out a file"])
def test_cvae_train_refuses_before_training(tmp_path: Path, monkeypatch, out: str, epochs: int, words: str, capsys) -> None:
    import rfc_gym.kinematic.train as cvae_train

    monkeypatch.setattr(cvae_train, "clip_state_sequences", lambda *a, **k: pytest.fail("training started"))
    (tmp_path / "FILE").write_text("x")
    target = {"DIR": str(tmp_path / "run"), "FILE": str(tmp_path / "FILE"), "": ""}[out]
    assert main(["cvae", "train", "--clips", "cartwheel", "--out", target, "--epochs", str(epochs)]) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "run" / "cvae.pt").exists()


# ------------------------------------------------------------------------------ run folders


def test_a_refused_start_leaves_no_run_folder(tmp_path: Path) -> None:
    from rfc_gym.sb3.run_lock import run_lock

    with pytest.raises(ValueError, match="refused"), run_lock(tmp_path / "run"):
        raise ValueError("refused")
    assert not (tmp_path / "run").exists()
    (tmp_path / "kept").mkdir()
    with run_lock(tmp_path / "kept"):  # a folder that existed stays, with its lock file
        pass
    assert [p.name for p in (tmp_path / "kept").iterdir()] == ["run.lock"]


class _Model:
    """What save_checkpoint asks of a model: save(path) and num_timesteps."""

    num_timesteps = 32

    def save(self, path) -> None:
        Path(path).write_bytes(b"model" * 1000)


class _FullDisk:
    """Statistics whose save hits a full disk, as ``write`` reports it: no file name."""

    def save(self, path) -> None:
        import errno

        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_checkpoint_on_a_full_disk_names_the_file_and_leaves_no_orphan(tmp_path: Path) -> None:
    from rfc_gym.sb3.checkpoint import save_checkpoint

    with pytest.raises(OSError, match=r"vec_normalize_it000001\.pkl \(No space left on device\); free disk space"):
        save_checkpoint(tmp_path, _Model(), _FullDisk(), 1, {})
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == []
    assert not (tmp_path / "checkpoint.json").exists()


def test_a_fetch_of_a_malformed_id_suggests_nothing_it_was_given(capsys) -> None:
    assert main(["data", "fetch", "999_999"]) != 0
    err = capsys.readouterr().err
    assert "unknown clip '999_999'" in err and "did you mean" not in err
    assert main(["data", "fetch", "9_2"]) != 0
    assert "did you mean '09_02'" in capsys.readouterr().err


# ------------------------------------------------------------------------------ the recipe (YAML) and train's sizes


def _recipe(tmp_path: Path, **changes) -> Path:
    """The project's Implicit entry with ``changes``, in a file of its own."""
    import yaml

    from rfc_gym.sb3.recipe import find_config

    entry = {**yaml.safe_load(find_config().read_text())[IMPLICIT], **changes}
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump({IMPLICIT: entry}))
    return path


@pytest.mark.parametrize("changes, words", [
    ({"policy_kwargs": "th.os.system('touch PWNED') or dict(value_lr_ratio=6.0)"}, r"not allowed.*never executed"),
    ({"policy_kwargs": "dict(activation_fn=__import__('os').system)"}, r"not allowed"),
    ({"policy_kwargs": "dict(net_arch=open('/etc/passwd'))"}, r"not allowed"),
    ({"normalize": "eval('1')"}, r"not allowed"),
    ({"gamma": 2.0}, r"gamma must be a number > 0 and <= 1"),
    ({"clip_range": -0.2}, r"clip_range must be a number > 0 and <= 1"),
    ({"batch_size": 0}, r"batch_size must be a number >= 2"),
    ({"batch_size": 1}, r"batch_size must be a number >= 2"),
    ({"n_epochs": 0}, r"n_epochs must be a number >= 1"),
    ({"learning_rate": "lin_nan"}, r"learning_rate: 'lin_nan' is not a number"),
    ({"n_steps": 100_000_000}, r"n_steps must be a number >= 1 and <= 1e\+06"),
    ({"n_envs": 100_000}, r"n_envs must be a number >= 1 and <= 4096"),
    ({"callback": ["rfc_gym.sb3.recipe.LinearSchedule"]}, r"not a stable_baselines3"),
], ids=["code in policy_kwargs", "import in policy_kwargs", "open in policy_kwargs", "eval in normalize", "gamma 2",
        "negative clip", "batch 0", "batch 1", "no epochs", "nan schedule", "n_steps 1e8", "n_envs 1e5", "not a callback"])
def test_the_recipe_is_checked_before_anything_runs(tmp_path: Path, changes: dict, words: str, monkeypatch) -> None:
    from rfc_gym.sb3.recipe import load_hyperparams

    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=words):
        load_hyperparams(IMPLICIT, _recipe(tmp_path, **changes))
    assert not (tmp_path / "PWNED").exists()


def test_the_recipe_parses_what_the_shipped_file_uses() -> None:
    from torch import nn

    from rfc_gym.sb3.recipe import parse_expression

    assert parse_expression("dict(value_lr_ratio=6.0, actor_max_grad_norm=40.0)", "x") == {
        "value_lr_ratio": 6.0, "actor_max_grad_norm": 40.0}
    assert parse_expression("dict(net_arch=dict(pi=[512, 256]), activation_fn=th.nn.ReLU)", "x") == {
        "net_arch": {"pi": [512, 256]}, "activation_fn": nn.ReLU}
    assert parse_expression("{'norm_obs': True, 'clip_obs': -1e3}", "x") == {"norm_obs": True, "clip_obs": -1000.0}


@pytest.mark.parametrize("args, words", [
    (["--n-steps", "100000000"], r"n_steps must be a number >= 1 and <= 1e\+06"),
    (["--n-envs", "100000"], r"n_envs must be a number >= 1 and <= 4096"),
    (["--update-threads", "1000"], r"--update-threads: must be at most"),
    (["--batch-size", "1"], r"batch_size must be a number >= 2"),
], ids=["n_steps 1e8", "n_envs 1e5", "1000 threads", "batch 1"])
def test_train_refuses_sizes_out_of_bounds_at_once(tmp_path: Path, args: list[str], words: str, capsys) -> None:
    import re
    import time

    start = time.perf_counter()
    code = main(["train", "--env", IMPLICIT, "--clip", "cartwheel", "--out", str(tmp_path / "run"), *args])
    err = capsys.readouterr().err
    assert code == 2 and re.search(words, err), err
    assert time.perf_counter() - start < 30  # refused before any env is built, not after a search
    assert not (tmp_path / "run").exists()
