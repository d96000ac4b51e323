"""CVAE kinematic policy: state representation, model, loss, data windows, training,
checkpoints, CLI sampling. Tiny models, a few steps each; no network."""

from __future__ import annotations

import argparse
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from rfc_gym import math3d
from rfc_gym.kinematic.dataset import StateSequence, WindowSampler, clip_state_sequences, split_heldout
from rfc_gym.kinematic.model import CVAE, CVAEConfig, cvae_loss
from rfc_gym.kinematic.state import (
    continuation_to_qpos,
    qpos_qvel_to_states,
    rot6d_to_quat,
    state_dim,
    state_structure,
    states_to_qpos,
    states_to_qvel,
)
from rfc_gym.kinematic.train import (
    CheckpointError,
    load_checkpoint,
    load_cvae,
    lr_factor,
    resolve_compute_dtype,
    train_cvae,
)

SHARED = Path("/work/shared/cmu_mocap")
DT = 1.0 / 30.0
# Tiny model / run settings shared by the training tests.
TINY = dict(z_dim=8, hidden_size=32, mlp_sizes=(32,), progress=False)

torch.set_num_threads(1)  # the test machine is shared


# -- helpers --------------------------------------------------------------------------------
def _free_hinge_model(nh: int) -> mujoco.MjModel:
    """A free-root chain of ``nh`` hinges (only the joint layout matters here)."""
    chain = "".join('<body><joint type="hinge" axis="0 1 0"/><geom size="0.05"/>' for _ in range(nh))
    xml = (f'<mujoco><worldbody><body><freejoint/><geom size="0.1"/>{chain}{"</body>" * nh}'
           "</body></worldbody></mujoco>")
    return mujoco.MjModel.from_xml_string(xml)


def _flip_qpos(T: int = 61, nh: int = 5, yaw0: float = 0.3) -> np.ndarray:
    """A root that walks a curve, turns and does a full backward somersault per second (its
    body x axis passes through vertical, so the heading jumps by π twice per turn)."""
    t = np.arange(T) * DT
    qpos = np.zeros((T, 7 + nh))
    qpos[:, 0], qpos[:, 1], qpos[:, 2] = np.cos(t), 0.5 * t**2, 1.0 + 0.1 * np.sin(3 * t)
    yaw = math3d.yaw_quat(0.8 * t + yaw0)
    pitch = math3d.quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 2 * np.pi * t)
    roll = math3d.quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.3 * np.sin(2 * t))
    qpos[:, 3:7] = math3d.quat_mul(yaw, math3d.quat_mul(pitch, roll))
    qpos[:, 7:] = np.sin(np.outer(t, np.arange(1, nh + 1)))
    return qpos


def _mj_qvel(model: mujoco.MjModel, qpos: np.ndarray, central: bool) -> np.ndarray:
    """qvel by MuJoCo's own finite differences (independent of rfc_gym's frame conventions)."""
    T = len(qpos)
    qvel = np.zeros((T, model.nv))
    for i in range(T):
        a, b = (max(i - 1, 0), min(i + 1, T - 1)) if central else (min(i, T - 2), min(i, T - 2) + 1)
        mujoco.mj_differentiatePos(model, qvel[i], (b - a) * DT, qpos[a], qpos[b])
    return qvel


def _synthetic_clip(T: int = 90, nh: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Smooth sinusoidal hinges on a turning, bobbing root; forward-difference qvel."""
    r = np.random.default_rng(seed)
    t = np.arange(T) * DT
    qpos = np.zeros((T, 7 + nh))
    qpos[:, 0], qpos[:, 2] = t, 1.0 + 0.1 * np.sin(3 * t)
    qpos[:, 3:7] = math3d.quat_mul(
        math3d.yaw_quat(0.5 * t), math3d.quat_from_axis_angle(np.array([1.0, 0, 0]), 0.2 * np.sin(2 * t))
    )
    qpos[:, 7:] = np.sin(2 * t[:, None] + r.uniform(0, 6, nh))
    return qpos, _mj_qvel(_free_hinge_model(nh), qpos, central=False)


@pytest.fixture(scope="module")
def real_clip():
    """The real backflip reference (qpos, qvel) when the CMU data and loader are available."""
    if not SHARED.is_dir():
        pytest.skip("CMU files of /work/shared not available")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RFC_GYM_DATA_DIR", str(SHARED))
        mp.setenv("RFC_GYM_OFFLINE", "1")
        from rfc_gym.mocap.reference import load_reference

        ref = load_reference("backflip")
    return ref.qpos, ref.qvel


@pytest.fixture(scope="module")
def train_clips(real_clip):
    return {"backflip": real_clip}


def _tiny_model(d: int = 9 * 2 + 13, p: int = 4, f: int = 6, seed: int = 0) -> CVAE:
    torch.manual_seed(seed)
    return CVAE(CVAEConfig(state_dim=d, past_frames=p, future_frames=f, z_dim=8, hidden_size=32, mlp_sizes=(32,)))


# -- state -------------------------------------------------------------------------------------
def test_state_structure_is_contiguous_and_sized():
    s = state_structure(7 + 5, 6 + 5)
    sizes = {k: v.stop - v.start for k, v in s.items()}
    assert sizes == {"root_height": 1, "root_rot6d": 6, "joint_pos": 5, "root_lin_vel": 3,
                     "root_ang_vel": 3, "joint_vel": 5}
    ordered = list(s.values())
    assert ordered[0].start == 0 and all(a.stop == b.start for a, b in zip(ordered, ordered[1:]))
    assert ordered[-1].stop == state_dim(12, 11) == 13 + 2 * 5
    with pytest.raises(ValueError, match="nq = 7"):
        state_structure(12, 12)


def test_state_values_by_hand():
    # Root at (1, 2, 0.9) facing +y (yaw 90°), pitched by 30° about its own y axis.
    th = np.radians(30)
    q = math3d.quat_mul(math3d.yaw_quat(np.pi / 2), math3d.quat_from_axis_angle(np.array([0, 1.0, 0]), th))
    qpos = np.concatenate([[1.0, 2.0, 0.9], q, [0.1, -0.2]])
    # World velocity (0, 1, 0.5): forward in the heading frame. Body ω = pitch rate 1 rad/s
    # about body y = world -x = heading-frame +y.
    qvel = np.array([0.0, 1.0, 0.5, 0.0, 1.0, 0.0, 3.0, 4.0])
    x = qpos_qvel_to_states(qpos, qvel)
    s = state_structure(9, 8)
    np.testing.assert_allclose(x[s["root_height"]], [0.9])
    np.testing.assert_allclose(x[s["root_rot6d"]], [np.cos(th), 0, -np.sin(th), 0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(x[s["joint_pos"]], [0.1, -0.2])
    np.testing.assert_allclose(x[s["root_lin_vel"]], [1.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(x[s["root_ang_vel"]], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(x[s["joint_vel"]], [3.0, 4.0])


def test_state_is_heading_and_ground_position_invariant():
    model = _free_hinge_model(5)
    qpos = _flip_qpos()
    qvel = _mj_qvel(model, qpos, central=True)
    moved = qpos.copy()
    turn = math3d.yaw_quat(1.234)
    moved[:, :3] = math3d.quat_rotate(turn, qpos[:, :3]) + np.array([5.0, -3.0, 0.0])
    moved[:, 3:7] = math3d.quat_mul(turn, qpos[:, 3:7])
    np.testing.assert_allclose(
        qpos_qvel_to_states(qpos, qvel), qpos_qvel_to_states(moved, _mj_qvel(model, moved, central=True)),
        atol=1e-9,
    )


def test_rot6d_to_quat_matches_rotation_and_tolerates_unnormalised_columns():
    q = math3d.quat_normalize(np.random.default_rng(0).normal(size=(200, 4)))
    m = math3d.quat_to_mat(q)
    six = np.concatenate([2.0 * m[:, :, 0], 0.5 * m[:, :, 1] + 0.3 * m[:, :, 0]], axis=1)
    back = rot6d_to_quat(six)
    assert np.degrees(math3d.quat_angle(math3d.quat_mul(math3d.quat_conj(back), q))).max() < 1e-6


@pytest.mark.parametrize("central,rule,xy_tol,deg_tol", [(False, "forward", 1e-9, 1e-6),
                                                          (True, "trapezoid", 0.01, 0.5)])
def test_round_trip_synthetic_flip(central, rule, xy_tol, deg_tol):
    """MuJoCo-differentiated velocities of a somersaulting root integrate back to its path."""
    model = _free_hinge_model(5)
    qpos = _flip_qpos()
    qvel = _mj_qvel(model, qpos, central=central)
    x = qpos_qvel_to_states(qpos, qvel)
    back = states_to_qpos(x, qpos[0, :2], math3d.heading_yaw(qpos[0, 3:7]), DT, rule=rule)
    assert np.abs(back[:, :2] - qpos[:, :2]).max() < xy_tol
    ang = math3d.quat_angle(math3d.quat_mul(math3d.quat_conj(back[:, 3:7]), qpos[:, 3:7]))
    assert np.degrees(ang).max() < deg_tol
    np.testing.assert_array_equal(back[:, 2], qpos[:, 2])
    np.testing.assert_array_equal(back[:, 7:], qpos[:, 7:])
    np.testing.assert_allclose(states_to_qvel(x, back), qvel, atol=2e-3 if central else 1e-6)


def test_round_trip_real_clip(real_clip):
    qpos, qvel = real_clip
    x = qpos_qvel_to_states(qpos, qvel)
    back = states_to_qpos(x, qpos[0, :2], math3d.heading_yaw(qpos[0, 3:7]), DT)
    assert np.linalg.norm(back[30, :2] - qpos[30, :2]) < 0.03  # 1 s in
    assert np.linalg.norm(back[:, :2] - qpos[:, :2], axis=1).max() < 0.03
    ang = math3d.quat_angle(math3d.quat_mul(math3d.quat_conj(back[:, 3:7]), qpos[:, 3:7]))
    assert np.degrees(ang).max() < 1.0
    np.testing.assert_array_equal(back[:, 7:], qpos[:, 7:])
    np.testing.assert_array_equal(back[:, 2], qpos[:, 2])
    # A continuation started mid-clip lands on the clip's own later frames.
    cont = continuation_to_qpos(qpos[19], x[19], x[20:40], DT)
    assert np.linalg.norm(cont[:, :2] - qpos[20:40, :2], axis=1).max() < 0.03


# -- model and loss ----------------------------------------------------------------------------
def test_model_shapes_and_seeded_sampling():
    m = _tiny_model()
    past, fut = torch.randn(3, 4, 31), torch.randn(3, 6, 31)
    mu, logvar = m.encode(past, fut)
    assert mu.shape == logvar.shape == (3, 8)
    assert m.decode(past, torch.zeros(3, 8)).shape == (3, 6, 31)
    a = m.sample(past, torch.Generator().manual_seed(7))
    b = m.sample(past, torch.Generator().manual_seed(7))
    c = m.sample(past, torch.Generator().manual_seed(8))
    assert a.shape == (3, 6, 31)
    assert torch.equal(a, b) and not torch.allclose(a, c)
    with pytest.raises(ValueError, match=r"past must be \(batch, 4, 31\)"):
        m.sample(torch.randn(3, 5, 31))


def test_normalisation_lives_in_the_state_dict():
    mean, std = np.arange(31.0), np.full(31, 2.0)
    std[3] = 0.0  # a constant dimension is left unscaled
    m = CVAE(CVAEConfig(state_dim=31, past_frames=4, future_frames=6, z_dim=8, hidden_size=32), mean, std)
    sd = m.state_dict()
    assert torch.equal(sd["mean"], torch.arange(31.0)) and sd["std"][3] == 1.0 and sd["std"][0] == 2.0
    x = torch.ones(1, 1, 31)
    assert m.normalize(x)[0, 0, 0] == pytest.approx(0.5) and m.normalize(x)[0, 0, 3] == pytest.approx(-2.0)


def test_reconstruction_term_by_hand():
    fut, rec = torch.zeros(2, 6, 5), torch.ones(2, 6, 5)
    out = cvae_loss(fut, rec, torch.zeros(2, 3), torch.zeros(2, 3), beta=10.0, kl_tolerance=0.0)
    assert float(out["recon"]) == pytest.approx(6 * 5 / 20.0)  # ‖1‖² over 6 frames × 5 dims / 2β
    assert float(out["kl"]) == pytest.approx(0.0)


def _kl_grad(mu_rows: list[float], z: int = 8):
    mu = torch.tensor([[m] * z for m in mu_rows], requires_grad=True)
    logvar = torch.zeros_like(mu, requires_grad=True)
    zeros = torch.zeros(len(mu_rows), 2, 3)
    out = cvae_loss(zeros, zeros, mu, logvar, beta=10.0, kl_tolerance=10.0)
    out["kl_term"].backward()
    return {k: v.detach() for k, v in out.items()}, mu.grad


def test_kl_tolerance_applies_to_the_batch_mean():
    # μ = 1 in 8 dims, σ = 1: KL = ½·8·1² = 4 per window < 10 → term held at 10, no gradient.
    out, g = _kl_grad([1.0, 1.0])
    assert float(out["kl"]) == pytest.approx(4.0) and float(out["kl_term"]) == pytest.approx(10.0)
    assert torch.count_nonzero(g) == 0
    # μ = 2: KL = 16 > 10 → d(mean KL)/dμ = μ / B = 1.
    out, g = _kl_grad([2.0, 2.0])
    assert float(out["kl_term"]) == pytest.approx(16.0)
    torch.testing.assert_close(g, torch.ones_like(g))
    # Window KLs 4 and 20 (μ² = 5): batch mean 12 > 10, so even the window below the
    # tolerance gets its ordinary gradient μ / B = 0.5 (per-window free bits would give 0).
    out, g = _kl_grad([1.0, 5.0**0.5])
    assert float(out["kl"]) == pytest.approx(12.0)
    torch.testing.assert_close(g[0], torch.full((8,), 0.5))
    torch.testing.assert_close(g[1], torch.full((8,), 5.0**0.5 / 2))


# -- data --------------------------------------------------------------------------------------
def _index_seq(name: str, T: int, base: float) -> StateSequence:
    """A sequence whose every state entry is ``base + frame index`` (so windows are readable)."""
    x = np.repeat((base + np.arange(T, dtype=float))[:, None], 15, axis=1)
    return StateSequence(name, x, np.zeros((T, 8)))


def test_windows_are_consecutive_frames_and_seeded():
    seqs = [_index_seq("a", 20, 0.0), _index_seq("b", 12, 1000.0), _index_seq("short", 5, 5000.0)]
    ws = WindowSampler(seqs, past_frames=3, future_frames=4)
    assert ws.num_windows == (20 - 7 + 1) + (12 - 7 + 1) and ws.names == ["a", "b"]
    past, fut = ws.sample(500, np.random.default_rng(1))
    win = np.concatenate([past, fut], axis=1)[:, :, 0]
    assert past.shape == (500, 3, 15) and fut.shape == (500, 4, 15)
    np.testing.assert_array_equal(np.diff(win, axis=1), 1.0)  # consecutive frames of one clip
    starts = win[:, 0]
    assert set(starts) <= set(range(0, 14)) | set(1000.0 + np.arange(6))
    assert len(set(starts)) == 20  # every valid start is drawn
    again = ws.sample(500, np.random.default_rng(1))[0]
    np.testing.assert_array_equal(past, again)
    with pytest.raises(ValueError, match="full window of 40"):
        WindowSampler(seqs, 20, 20)


def test_heldout_split_keeps_tails_disjoint():
    seqs = [_index_seq("long", 100, 0.0), _index_seq("tiny", 12, 1000.0)]
    split = split_heldout(seqs, window=10, heldout_fraction=0.2)
    (tr_long, tr_tiny), (held,) = split.train, split.heldout
    np.testing.assert_array_equal(tr_long.x[:, 0], np.arange(80))
    np.testing.assert_array_equal(held.x[:, 0], np.arange(80, 100))
    assert tr_tiny.num_frames == 12 and split.whole_train == ["tiny"]
    assert split_heldout(seqs, 10, 0.0).heldout == []


# -- training and checkpoints ------------------------------------------------------------------
def test_lr_factor_by_hand():
    assert [lr_factor(e, 200, 800) for e in (0, 199, 200, 600, 999, 1000)] == pytest.approx(
        [1, 1, 1, 0.5, 1 / 800, 0])


def test_tiny_training_lowers_the_loss(tmp_path, train_clips):
    res = train_cvae(train_clips, tmp_path, epochs=12, windows_per_epoch=128, batch_size=32, p=5, f=10,
                     lr=3e-3, heldout_fraction=0.0, checkpoint_every=100, **TINY)
    first, last = res.history[0]["recon"], res.history[-1]["recon"]
    assert last < 0.6 * first, (first, last)
    assert (tmp_path / "cvae.pt").is_file() and any((tmp_path / "tensorboard").iterdir())
    model = load_cvae(tmp_path)
    assert not model.training and model.config.past_frames == 5 and model.config.nq == train_clips["backflip"][0].shape[1]


def test_resume_continues_exactly(tmp_path):
    clips = {"synthetic": _synthetic_clip()}
    kw = dict(windows_per_epoch=64, batch_size=16, p=4, f=6, lr=1e-3, lr_fixed_epochs=1, lr_decay_epochs=4,
              heldout_fraction=0.0, checkpoint_every=1, **TINY)
    straight = train_cvae(clips, tmp_path / "a", epochs=4, **kw)
    train_cvae(clips, tmp_path / "b", epochs=2, **kw)
    ckpt = load_checkpoint(tmp_path / "b")
    assert ckpt["epoch"] == 2 and ckpt["scheduler"]["last_epoch"] == 2
    resumed = train_cvae(clips, tmp_path / "b", epochs=4, resume=True, **kw)
    assert [r["epoch"] for r in resumed.history] == [3, 4]
    # lr during 0-based epochs 2, 3 with 1 fixed + 4 decay epochs: 1 − 1/4, 1 − 2/4 of 1e-3.
    assert [r["lr"] for r in resumed.history] == pytest.approx([0.75e-3, 0.5e-3])
    assert [r["loss"] for r in resumed.history] == [r["loss"] for r in straight.history[2:]]
    for (k, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), k
    assert load_checkpoint(tmp_path / "b")["epoch"] == 4


def test_bad_checkpoints_are_refused(tmp_path):
    clips = {"synthetic": _synthetic_clip()}
    kw = dict(windows_per_epoch=16, batch_size=16, p=4, f=6, heldout_fraction=0.0, **TINY)
    train_cvae(clips, tmp_path, epochs=1, **kw)
    with pytest.raises(FileExistsError, match="resume"):
        train_cvae(clips, tmp_path, epochs=1, **kw)
    with pytest.raises(CheckpointError, match=r"config\.future_frames"):
        train_cvae(clips, tmp_path, epochs=2, resume=True, **{**kw, "f": 7})
    ckpt = tmp_path / "cvae.pt"
    ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])  # truncated write
    with pytest.raises(CheckpointError, match="corrupt"):
        load_cvae(tmp_path)
    with pytest.raises(CheckpointError, match="corrupt"):
        train_cvae(clips, tmp_path, epochs=2, resume=True, **kw)
    torch.save({"hello": 1}, ckpt)
    with pytest.raises(CheckpointError, match="not an rfc_gym CVAE checkpoint"):
        load_cvae(ckpt)
    with pytest.raises(FileNotFoundError, match="no CVAE checkpoint"):
        load_cvae(tmp_path / "missing")


def test_compute_dtype_is_a_training_setting(tmp_path):
    clips = {"synthetic": _synthetic_clip()}
    kw = dict(windows_per_epoch=16, batch_size=16, p=4, f=6, heldout_fraction=0.0, **TINY)
    before = torch.get_num_threads()
    res = train_cvae(clips, tmp_path, epochs=1, compute_dtype="bfloat16", threads=2, **kw)
    assert torch.get_num_threads() == before  # restored
    assert np.isfinite(res.history[0]["loss"])
    assert load_checkpoint(tmp_path)["settings"]["compute_dtype"] == "bfloat16"
    with pytest.raises(CheckpointError, match=r"settings\.compute_dtype"):
        train_cvae(clips, tmp_path, epochs=2, resume=True, compute_dtype="float32", **kw)
    with pytest.raises(ValueError, match="compute_dtype"):
        train_cvae(clips, tmp_path / "b", epochs=1, compute_dtype="float16", **kw)
    with pytest.raises(ValueError, match="threads"):
        train_cvae(clips, tmp_path / "c", epochs=1, threads=0, **kw)
    assert resolve_compute_dtype("auto") in ("float32", "bfloat16")
    assert resolve_compute_dtype("float32") == "float32"


# -- CLI -------------------------------------------------------------------------------------------
def test_cli_parses_and_samples_write_npz(tmp_path):
    from rfc_gym.cli import cvae_cmd

    parser = argparse.ArgumentParser()
    cvae_cmd.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["cvae", "sample", "--model", "m", "--clip", "cartwheel", "--out", "s.npz"])
    assert (args.n, args.seed, args.func) == (5, 0, cvae_cmd.cmd_sample)
    args = parser.parse_args(["cvae", "train", "--clips", "a", "b", "--out", "d", "--resume"])
    assert args.clips == ["a", "b"] and args.resume and args.epochs == 1000
    assert (args.compute_dtype, args.threads) == ("auto", None)
    args = parser.parse_args(["cvae", "train", "--out", "d", "--compute-dtype", "float32", "--threads", "1"])
    assert (args.compute_dtype, args.threads) == ("float32", 1)

    qpos, qvel = _synthetic_clip(T=40)
    (seq,) = clip_state_sequences({"synthetic": (qpos, qvel)})
    model = _tiny_model(d=seq.x.shape[1])
    s = cvae_cmd.sample_continuations(model, seq, n=3, start=2, seed=5)
    assert s.qpos.shape == (3, 10, qpos.shape[1]) and s.future_x.shape == (3, 6, seq.x.shape[1])
    np.testing.assert_array_equal(s.qpos[:, :4], np.broadcast_to(qpos[2:6], (3, 4, qpos.shape[1])))
    # Frame p is one forward-Euler step of the last observed frame's root velocity.
    np.testing.assert_allclose(s.qpos[:, 4, :2], np.broadcast_to(qpos[5, :2] + DT * qvel[5, :2], (3, 2)),
                               atol=1e-12)
    out = tmp_path / "samples.npz"
    cvae_cmd.write_samples(out, s)
    with np.load(out) as z:
        np.testing.assert_array_equal(z["qpos"], s.qpos)
        assert str(z["clip"]) == "synthetic" and z["reference_qpos"].shape == (10, qpos.shape[1])
    with pytest.raises(ValueError, match="suffix"):
        cvae_cmd.write_samples(tmp_path / "samples.txt", s)


def test_cli_train_then_sample_real_clip(tmp_path, monkeypatch, real_clip, capsys):
    from rfc_gym.cli import cvae_cmd

    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(SHARED))
    monkeypatch.setenv("RFC_GYM_OFFLINE", "1")
    parser = argparse.ArgumentParser()
    cvae_cmd.register(parser.add_subparsers(dest="command"))
    run = lambda argv: (lambda a: a.func(a))(parser.parse_args(argv))  # noqa: E731
    assert run(["cvae", "train", "--clips", "backflip", "--out", str(tmp_path / "m"), "--epochs", "1",
                "--windows-per-epoch", "8", "--batch-size", "8", "--past", "5", "--future", "5",
                "--no-progress"]) == 0
    assert run(["cvae", "train", "--clips", "backflip", "--out", str(tmp_path / "m")]) == 2  # no --resume
    assert "--resume" in capsys.readouterr().err
    out = tmp_path / "s.npz"
    assert run(["cvae", "sample", "--model", str(tmp_path / "m"), "--clip", "backflip", "--n", "2",
                "--out", str(out), "--seed", "3"]) == 0
    with np.load(out) as z:
        assert z["qpos"].shape == (2, 10, real_clip[0].shape[1])
        np.testing.assert_array_equal(z["past_qpos"], real_clip[0][:5])
