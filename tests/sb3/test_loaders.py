"""Models and their observation statistics travel together: every loader pairs a model with the
statistics of the same moment of training or refuses, naming both files.

Real runs: a 3-iteration ``rfc-gym train`` run (checkpoint every iteration) and the tiny RL Zoo
run of ``conftest.zoo_run``. Expected statistics are read back with ``pickle`` directly and
compared with what the loader picked; "same metrics" compares against an evaluation of the
same files through the ``rfc-gym`` run layout.
"""

from __future__ import annotations

import json
import pickle
import re
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402

import rfc_gym  # noqa: E402, F401
from conftest import ZOO_ENV_ID, ZOO_KWARGS, ZOO_STEPS  # noqa: E402
from rfc_gym.cli import main  # noqa: E402
from rfc_gym.sb3.loading import ZOO_BEST_CALLBACK, ZOO_BEST_STATS, PairingError, load_policy  # noqa: E402

ENV_ID = "RFCHumanoid-Implicit-v0"
N_ENVS, N_STEPS = 2, 16


@pytest.fixture(scope="module")
def run(tmp_path_factory, cmu_env) -> Path:
    from rfc_gym.sb3.train import TrainConfig, train

    out = tmp_path_factory.mktemp("loaders") / "run"
    train(TrainConfig(env_id=ENV_ID, clip="cartwheel", out_dir=out, timesteps=3 * N_ENVS * N_STEPS, n_envs=N_ENVS,
                      n_steps=N_STEPS, batch_size=32, checkpoint_every=1, progress_bar=False, tensorboard=False,
                      verbose=0, threads=1, update_threads=1, vec_env="dummy"))
    return out


def pickled_mean(path: Path) -> np.ndarray:
    with open(path, "rb") as fh:
        return pickle.load(fh).obs_rms.mean


def test_run_root_has_the_latest_pair(run: Path) -> None:
    ckpts = run / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == [
        "model_it000002.zip", "model_it000003.zip", "vec_normalize_it000002.pkl", "vec_normalize_it000003.pkl"]
    assert (run / "model.zip").read_bytes() == (ckpts / "model_it000003.zip").read_bytes()
    assert (run / "vecnormalize.pkl").read_bytes() == (ckpts / "vec_normalize_it000003.pkl").read_bytes()
    assert not list(run.glob(".*.tmp"))  # no temporaries left
    # SB3's own way: PPO.load + VecNormalize.load + evaluate_policy.
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    model = PPO.load(run / "model.zip", device="cpu")
    venv = VecNormalize.load(str(run / "vecnormalize.pkl"), DummyVecEnv([lambda: gym.make(ENV_ID, clip="cartwheel")]))
    venv.training, venv.norm_reward = False, False
    mean, _ = evaluate_policy(model, venv, n_eval_episodes=1)
    assert np.isfinite(mean)
    venv.close()


def test_each_file_of_a_run_gets_its_own_iteration(run: Path) -> None:
    ckpts = run / "checkpoints"
    for it in (2, 3):
        policy = load_policy(ckpts / f"model_it{it:06d}.zip")
        assert policy.stats_path == ckpts / f"vec_normalize_it{it:06d}.pkl"
        np.testing.assert_array_equal(policy.obs_rms.obs_rms.mean, pickled_mean(ckpts / f"vec_normalize_it{it:06d}.pkl"))
        assert policy.env_id == ENV_ID and policy.clip == "cartwheel"
    root = load_policy(run / "model.zip")
    assert root.stats_path == run / "vecnormalize.pkl"
    folder = load_policy(run)
    np.testing.assert_array_equal(folder.obs_rms.obs_rms.mean, root.obs_rms.obs_rms.mean)


def test_mismatched_iteration_is_refused_naming_both(run: Path, tmp_path: Path) -> None:
    # A run whose iteration-3 statistics are gone: model_it3 is not paired with it2's.
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    (copy / "checkpoints" / "vec_normalize_it000003.pkl").unlink()
    with pytest.raises(PairingError, match=r"vec_normalize_it000003\.pkl.*vec_normalize_it000002\.pkl"):
        load_policy(copy / "checkpoints" / "model_it000003.zip")
    # The root pair split (statistics of iteration 2 copied over): refused, naming both files.
    shutil.copyfile(copy / "checkpoints" / "vec_normalize_it000002.pkl", copy / "vecnormalize.pkl")
    with pytest.raises(PairingError, match=r"vecnormalize\.pkl is not the statistics of .*model\.zip"):
        load_policy(copy / "model.zip")
    # Outside a run: a model with a `vecnormalize.pkl` of an older iteration beside it.
    loose = tmp_path / "loose"
    loose.mkdir()
    shutil.copyfile(run / "checkpoints" / "model_it000003.zip", loose / f"{ENV_ID}.zip")
    shutil.copyfile(run / "checkpoints" / "vec_normalize_it000002.pkl", loose / "vecnormalize.pkl")
    with pytest.raises(PairingError, match=r"vecnormalize\.pkl and .*\.zip are not from the same moment.*older"):
        load_policy(loose / f"{ENV_ID}.zip")
    assert main(["eval", str(loose / f"{ENV_ID}.zip"), "--clip", "cartwheel", "--episodes", "1"]) == 2
    # ... and with the right one it loads.
    shutil.copyfile(run / "checkpoints" / "vec_normalize_it000003.pkl", loose / "vecnormalize.pkl")
    assert load_policy(loose / f"{ENV_ID}.zip").stats_path == loose / "vecnormalize.pkl"


def test_bare_model_without_statistics(run: Path, tmp_path: Path, capsys) -> None:
    bare = tmp_path / f"{ENV_ID}.zip"
    shutil.copyfile(run / "model.zip", bare)
    assert main(["eval", str(bare), "--clip", "cartwheel", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "no observation statistics" in err and "--no-normalize" in err and "--vec-normalize" in err
    assert main(["eval", str(bare), "--clip", "cartwheel", "--episodes", "1", "--no-normalize"]) == 0
    assert "statistics: none" in capsys.readouterr().out


# ------------------------------------------------------------------------------ RL Zoo


def test_zoo_run_folder_reads_clip_and_env_kwargs(zoo_run: Path, tmp_path: Path) -> None:
    from rfc_gym.sb3.evaluate import evaluate

    policy = load_policy(zoo_run)
    assert policy.env_id == ZOO_ENV_ID and policy.clip == ZOO_KWARGS["clip"]
    assert policy.env_kwargs == {k: v for k, v in ZOO_KWARGS.items() if k != "clip"}
    assert policy.model_path == zoo_run / f"{ZOO_ENV_ID}.zip"
    assert policy.stats_path == zoo_run / ZOO_ENV_ID / "vecnormalize.pkl"
    zoo_report = evaluate(zoo_run, episodes=2, seed=3)
    assert zoo_report["clip"] == ZOO_KWARGS["clip"]
    # The same files as an rfc-gym run (manifest written by hand): the same metrics.
    import hashlib

    from rfc_gym.sb3.checkpoint import MANIFEST_FORMAT

    ours = tmp_path / "as_rfc_run"
    (ours / "checkpoints").mkdir(parents=True)
    files = {}
    for key, src, name in (("model", zoo_run / f"{ZOO_ENV_ID}.zip", "model_it000001.zip"),
                           ("vec_normalize", zoo_run / ZOO_ENV_ID / "vecnormalize.pkl", "vec_normalize_it000001.pkl")):
        shutil.copyfile(src, ours / "checkpoints" / name)
        files[key] = {"path": f"checkpoints/{name}", "sha256": hashlib.sha256(src.read_bytes()).hexdigest()}
    data = json.loads(zipfile.ZipFile(zoo_run / f"{ZOO_ENV_ID}.zip").read("data"))
    spaces = gym.make(ZOO_ENV_ID, **ZOO_KWARGS)
    (ours / "checkpoint.json").write_text(json.dumps({
        "format": MANIFEST_FORMAT, "env_id": ZOO_ENV_ID, "clip": ZOO_KWARGS["clip"], "env_kwargs": ZOO_KWARGS,
        "seed": 0, "n_envs": int(data["n_envs"]), "n_steps": int(data["n_steps"]), "batch_size": int(data["batch_size"]),
        "total_timesteps": int(data["num_timesteps"]), "num_timesteps": int(data["num_timesteps"]), "iteration": 1,
        "obs_shape": list(spaces.observation_space.shape), "action_shape": list(spaces.action_space.shape),
        "files": files}))
    rfc_report = evaluate(ours, episodes=2, seed=3)
    for mode in ("frame0", "random"):
        a, b = zoo_report["results"][mode]["aggregate"], rfc_report["results"][mode]["aggregate"]
        for key in ("mpjpe_global_mm", "rotation_error_rad", "return", "num_frames"):
            assert a[key] == pytest.approx(b[key], rel=1e-9), (mode, key)


def zip_num_timesteps(path: Path) -> int:
    """The model's step count, read from its zip's ``data`` JSON."""
    with zipfile.ZipFile(path) as zf:
        return json.loads(zf.read("data"))["num_timesteps"]


def pickled_ret_count(path: Path) -> int:
    """The env steps VecNormalize statistics have counted (``ret_rms``: one per step)."""
    with open(path, "rb") as fh:
        return round(float(pickle.load(fh).ret_rms.count))


def test_zoo_best_model_has_the_statistics_of_its_moment(zoo_run: Path) -> None:
    best, own = zoo_run / "best_model.zip", zoo_run / ZOO_BEST_STATS
    assert pickled_ret_count(own) == zip_num_timesteps(best)
    policy = load_policy(best)
    assert (policy.model_path, policy.stats_path) == (best, own)
    # Its deterministic action: the model's on an observation normalised by hand with those statistics.
    with open(own, "rb") as fh:
        stats = pickle.load(fh)
    rms = stats.obs_rms
    obs = rms.mean + 3.0 * np.sqrt(rms.var) * np.random.default_rng(4).standard_normal(rms.mean.shape)
    by_hand = np.clip((obs - rms.mean) / np.sqrt(rms.var + stats.epsilon), -stats.clip_obs, stats.clip_obs)
    expected, _ = policy.model.predict(by_hand, deterministic=True)
    np.testing.assert_array_equal(policy.act(obs), expected)


def test_zoo_run_needs_the_zoo_extra(zoo_run: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "rl_zoo3.utils", None)  # as if rl_zoo3 were not installed
    with pytest.raises(ImportError, match=re.escape("pip install 'rfc_gym[zoo]'")):
        load_policy(zoo_run)


def test_zoo_best_model_and_checkpoints_are_not_paired_with_final_statistics(zoo_run: Path, tmp_path: Path) -> None:
    copy = tmp_path / "zoo"
    shutil.copytree(zoo_run, copy)
    # Without its own statistics, a best model of step 128 gets the final ones (step 256): refused,
    # naming the callback that keeps them.
    (copy / ZOO_BEST_STATS).unlink()
    shutil.copyfile(copy / "rl_model_128_steps.zip", copy / "best_model.zip")
    with pytest.raises(PairingError, match=r"not from the same moment.*" + re.escape(ZOO_BEST_CALLBACK)):
        load_policy(copy / "best_model.zip")
    # A best model of the last step is of the final statistics' moment: they are its own.
    shutil.copyfile(copy / f"{ZOO_ENV_ID}.zip", copy / "best_model.zip")
    assert load_policy(copy / "best_model.zip").stats_path == copy / ZOO_ENV_ID / "vecnormalize.pkl"
    with pytest.raises(PairingError, match=r"rl_model_vecnormalize_128_steps\.pkl"):
        load_policy(zoo_run / "rl_model_128_steps.zip")
    # SB3's CheckpointCallback(save_vecnormalize=True) naming: the pair of the same step loads.
    shutil.copyfile(copy / ZOO_ENV_ID / "vecnormalize.pkl", copy / f"rl_model_vecnormalize_{ZOO_STEPS}_steps.pkl")
    policy = load_policy(copy / f"rl_model_{ZOO_STEPS}_steps.zip")
    assert policy.stats_path == copy / f"rl_model_vecnormalize_{ZOO_STEPS}_steps.pkl"
    assert policy.clip == ZOO_KWARGS["clip"]


# ------------------------------------------------------------------------------ shipped models


def test_shipped_model_loads_in_one_line(run: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    import rfc_gym.models as models
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    monkeypatch.setenv(models.MODELS_ENV, str(tmp_path / "models"))
    models.package(run, tmp_path / "models" / "cartwheel-implicit")
    assert models.available() == ["cartwheel-implicit"]
    model, env = rfc_gym.models.load("cartwheel-implicit")
    assert isinstance(env, VecNormalize) and not env.training and not env.norm_reward
    np.testing.assert_array_equal(env.obs_rms.mean, pickled_mean(run / "vecnormalize.pkl"))
    assert env.get_attr("spec")[0].id == ENV_ID
    assert env.env_method("get_wrapper_attr", "reference")[0].clip_name == "cartwheel"
    mean, _ = evaluate_policy(model, env, n_eval_episodes=1)
    assert np.isfinite(mean)
    env.close()
    # The CLI takes the name or the folder.
    assert main(["eval", "cartwheel-implicit", "--episodes", "1"]) == 0
    assert main(["eval", str(tmp_path / "models" / "cartwheel-implicit"), "--episodes", "1", "--json"]) == 0
    out = capsys.readouterr().out
    assert "vecnormalize.pkl" in out
    # A damaged file is refused.
    with open(tmp_path / "models" / "cartwheel-implicit" / "vecnormalize.pkl", "ab") as fh:
        fh.write(b"x")
    with pytest.raises(PairingError, match="SHA-256"):
        rfc_gym.models.load("cartwheel-implicit")
    with pytest.raises(FileNotFoundError, match="cartwheel-implicit"):
        rfc_gym.models.load("no-such-model")


def test_package_leaves_out_the_optimizer_state(run: Path, tmp_path: Path) -> None:
    """A shipped model.zip is the run's without Adam's moments: the same policy weights, the same
    optimizer hyper-parameters, every other entry byte for byte, and PPO.load takes it."""
    import io
    import zipfile

    import torch
    from stable_baselines3 import PPO

    import rfc_gym.models as models

    models.package(run, tmp_path / "shipped")
    shipped = tmp_path / "shipped" / "model.zip"
    with zipfile.ZipFile(run / "model.zip") as full, zipfile.ZipFile(shipped) as small:
        assert full.namelist() == small.namelist()
        for name in full.namelist():
            if name != "policy.optimizer.pth":
                assert full.read(name) == small.read(name), name
        before, after = (torch.load(io.BytesIO(z.read("policy.optimizer.pth")), weights_only=True) for z in (full, small))
    assert before["state"] and after["state"] == {}
    assert after["param_groups"] == before["param_groups"]
    assert shipped.stat().st_size < (run / "model.zip").stat().st_size
    loaded, original = PPO.load(shipped, device="cpu"), PPO.load(run / "model.zip", device="cpu")
    for (key, value), (_, expected) in zip(loaded.policy.state_dict().items(), original.policy.state_dict().items(), strict=True):
        assert torch.equal(value, expected), key
    with pytest.raises(ValueError, match="not an SB3 model zip"):
        models.strip_optimizer_state(run / "vecnormalize.pkl", tmp_path / "x.zip")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as other:
        other.writestr("data", "{}")
    with pytest.raises(ValueError, match="no policy.optimizer.pth"):
        models.strip_optimizer_state(tmp_path / "other.zip", tmp_path / "x.zip")
    assert not (tmp_path / "x.zip").exists()


def test_view_of_a_run_logs_the_regulariser_reward(run: Path, tmp_path: Path) -> None:
    from rrd import by_step, read_rrd

    out = tmp_path / "run.rrd"
    assert main(["view", str(run), "--out", str(out), "--max-steps", "3"]) == 0
    values = by_step(read_rrd(out), "scalars/reward/residual", "Scalars:scalars")
    assert len(values) == 3 and all(0.0 < float(v[0]) <= 1.0 for v in values.values())


def test_a_packaged_manifest_names_no_machine_path(run: Path, tmp_path: Path) -> None:
    """package() keeps an eval report but names its files as models/NAME/..., and records no
    source run or commit."""
    import json

    import rfc_gym.models as models

    report = {"model": str(run), "model_file": str(run / "model.zip"), "statistics": str(run / "vecnormalize.pkl"),
              "results": {}}
    path = models.package(run, tmp_path / "models" / "x", notes="a note", eval_report=report)
    manifest = json.loads(path.read_text())
    assert (manifest["eval"]["model"], manifest["eval"]["model_file"], manifest["eval"]["statistics"]) == (
        "models/x", "models/x/model.zip", "models/x/vecnormalize.pkl")
    assert str(tmp_path) not in path.read_text() and str(run) not in path.read_text()
    assert "commit" not in manifest and "source_run" not in manifest and manifest["notes"] == "a note"


def test_a_packaged_manifest_keeps_the_settings_when_the_defaults_change(run: Path, tmp_path: Path,
                                                                          monkeypatch) -> None:
    """The run recorded only its clip; the shipped manifest holds every setting with the value it
    had (kd_ratio: the humanoid table's 0.1, feedforward: on for reference targets with gains), so a
    later change of a default does not change the env a shipped model loads with."""
    import json

    import rfc_gym.models as models
    from rfc_gym.envs import humanoid_env

    assert json.loads((run / "checkpoint.json").read_text())["env_kwargs"] in ({}, {"clip": "cartwheel"})
    path = models.package(run, tmp_path / "models" / "x")
    kwargs = json.loads(path.read_text())["env_kwargs"]
    assert kwargs["clip"] == "cartwheel" and kwargs["kd_ratio"] == 0.1 and kwargs["feedforward"] is True
    assert kwargs["residual"] == "implicit" and kwargs["frame_skip"] == 15 and kwargs["residual_scale"] == 1000.0
    assert not {"data_dir", "render_mode", "width", "height", "camera_name", "start_frame", "config"} & set(kwargs)

    # A default changed after packaging: the shipped model's env keeps the packaged value.
    init = humanoid_env.RFCHumanoidEnv.__init__
    names = init.__code__.co_varnames[1:init.__code__.co_argcount]
    defaults = dict(zip(names[-len(init.__defaults__):], init.__defaults__))
    monkeypatch.setattr(init, "__defaults__", tuple({**defaults, "termination_margin": 0.3}.values()))
    import gymnasium as gym

    assert gym.make(ENV_ID, clip="cartwheel").unwrapped.termination_margin == 0.3  # the patch took
    _, env = models.load(tmp_path / "models" / "x")
    assert kwargs["termination_margin"] == 0.1 == env.venv.envs[0].unwrapped.termination_margin
