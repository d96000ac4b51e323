"""Regression tests for hand-made hostile input: malformed ASF/AMC
files, env kwargs and reset options, episode boundaries, wrappers applied twice, and the
``rfc-gym`` commands' argument errors. Each case must end in a clear error naming the file and
line (parsers) or the argument and its allowed range (env, CLI), a flagged episode end, or a
bounded observation; never a hang, a traceback or a NaN.

Expected lines are found in the CMU files' own text here (``_line_of``), not taken from the
code under test. Run-folder cases (lock, resume, TensorBoard) are in tests/sb3/test_run_lock.py.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

import rfc_gym
import rfc_gym.cli
from rfc_gym.mocap.amc import read_amc
from rfc_gym.mocap.asf import read_asf
from rfc_gym.mocap.errors import MocapFormatError

SHARED = Path("/work/shared/cmu_mocap")
ASF = SHARED / "subjects" / "08" / "08.asf"
AMC = SHARED / "subjects" / "90" / "90_02.amc"
IMPLICIT = "RFCHumanoid-Implicit-v0"

pytestmark = pytest.mark.usefixtures("cmu_env")


@contextlib.contextmanager
def time_limit(seconds: float):
    """Fail (instead of hanging the suite) if the block runs longer than ``seconds``."""

    def on_alarm(signum, frame):
        raise TimeoutError(f"still running after {seconds} s: a hang")

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("the time limit needs SIGALRM, i.e. the main thread")
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _asf_lines() -> list[str]:
    return ASF.read_text().splitlines()


def _amc_lines(frames: int = 40) -> list[str]:
    """Header and the first ``frames`` frames of 90_02.amc (30 lines each: number + 29 bones)."""
    out, n = [], 0
    for line in AMC.read_text().splitlines():
        if line.strip().isdigit():
            n += 1
            if n > frames:
                break
        out.append(line)
    return out


def _line_of(lines: list[str], text: str, after: int = 0) -> int:
    """1-based number of the first line after line ``after`` whose stripped text starts with ``text``."""
    return next(i + 1 for i in range(after, len(lines)) if lines[i].strip().startswith(text))


def _bone_line(lines: list[str], bone: str, key: str) -> int:
    """Line of ``key`` inside bone ``bone``'s block."""
    return _line_of(lines, key, _line_of(lines, f"name {bone}"))


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def _edit(lines: list[str], k: int, new: str) -> list[str]:
    out = list(lines)
    out[k - 1] = new
    return out


def _refused(fn, path: Path, line: int, *words: str) -> MocapFormatError:
    with time_limit(20), pytest.raises(MocapFormatError) as info:
        fn(path)
    err = info.value
    assert (err.path, err.line) == (str(path), line), str(err)
    assert str(err).startswith(f"{path}:{line}: "), str(err)
    for w in words:
        assert w in str(err), str(err)
    return err


def _make_with(tmp_path: Path, asf: list[str] | None = None, amc: list[str] | None = None, **kw):
    """gym.make of the Implicit env on (possibly edited) copies of 08.asf and 90_02.amc."""
    a = _write(tmp_path / "08.asf", asf if asf is not None else _asf_lines())
    m = _write(tmp_path / "90_02.amc", amc if amc is not None else _amc_lines())
    return gym.make(IMPLICIT, clip=str(m), skeleton=str(a), **kw)


# ------------------------------------------------------------------ 1. skeleton graph


def test_root_as_a_child_is_refused_not_a_hang(tmp_path):
    """Issue case: 'ltoes root' in :hierarchy made gym.make loop forever in depth_first."""
    lines = _asf_lines()
    k = _line_of(lines, "lfoot ltoes")
    lines = lines[:k] + ["    ltoes root"] + lines[k:]
    path = _write(tmp_path / "08.asf", lines)
    _refused(read_asf, path, k + 1, "'root'", "no parent")
    with time_limit(20), pytest.raises(MocapFormatError, match=rf"08.asf:{k + 1}: "):
        _make_with(tmp_path, asf=lines)


def test_cycle_off_the_root_is_named(tmp_path):
    """Issue case: a cycle not through the root gave "ValueError: 'lfoot' is not in list"."""
    lines = _asf_lines()
    k = _line_of(lines, "ltibia lfoot")
    lines[k - 1] = "    ltibia"  # lfoot loses its parent ...
    lines.insert(_line_of(lines, "lfoot ltoes"), "    ltoes lfoot")  # ... and hangs under its own child
    path = _write(tmp_path / "08.asf", lines)
    err = _refused(read_asf, path, _line_of(lines, "ltoes lfoot"), "cycle", "lfoot", "ltoes", "root")
    assert "lfoot → ltoes → lfoot" in str(err) or "ltoes → lfoot → ltoes" in str(err)


@pytest.mark.parametrize("edit, words", [
    ("self", ("own child",)),
    ("two_parents", ("two parents", "lfemur")),
])
def test_other_hierarchy_errors(tmp_path, edit, words):
    lines = _asf_lines()
    k = _line_of(lines, "lfemur ltibia")
    lines[k - 1] += " lfemur" if edit == "self" else ""
    if edit == "two_parents":
        k = _line_of(lines, "rfemur rtibia")
        lines[k - 1] += " ltibia"
    _refused(read_asf, _write(tmp_path / "08.asf", lines), k, *words)


# ------------------------------------------------------------------ 2. numbers in the ASF


@pytest.mark.parametrize("bone, key, new, words", [
    ("lfemur", "length", "length nan", ("not a finite number",)),
    ("lfemur", "length", "length inf", ("not a finite number",)),
    ("lfemur", "length", "length -6.79288", ("length", "between")),
    ("lfemur", "length", "length 0", ("length", "between")),
    ("lfemur", "direction", "direction 0 0 0", ("zero direction",)),
    ("lfemur", "direction", "direction nan 1 0", ("not a finite number",)),
    ("lfemur", "axis", "axis 0 nan 20 XYZ", ("not a finite number",)),
    ("ltibia", "limits", "limits (170.0 -10.0)", ("lower limit", "upper")),
    ("ltibia", "limits", "limits (nan 170.0)", ("not a finite number",)),
    ("lfemur", "id", "id nan", ("integer",)),
    ("lfemur", "id", "id 1e400", ("integer",)),
    ("ltibia", "dof", "dof rx rx", ("listed twice",)),
    ("ltibia", "dof", "dof tx", ("translational",)),
])
def test_bad_asf_numbers_are_refused_at_their_line(tmp_path, bone, key, new, words):
    """Issue case: such values passed the parser and failed in MuJoCo's compiler under another
    bone's geom (``length nan`` on lfemur was blamed on ltibia_geom), or gave NaN observations."""
    lines = _asf_lines()
    k = _bone_line(lines, bone, key)
    if key == "limits" and bone == "ltibia":
        assert lines[k - 1].split() == ["limits", "(-10.0", "170.0)"]  # a one-dof bone: one line
    bad = _edit(lines, k, "    " + new)
    err = _refused(read_asf, _write(tmp_path / "08.asf", bad), k, *words)
    # The same error through the env constructor, before MuJoCo sees anything.
    with pytest.raises(MocapFormatError) as info:
        _make_with(tmp_path, asf=bad)
    assert str(info.value) == str(err)


@pytest.mark.parametrize("value", ["nan", "inf", "1e-300", "0", "-0.45"])
def test_bad_length_unit(tmp_path, value):
    lines = _asf_lines()
    k = _line_of(lines, "length 0.45")
    _refused(read_asf, _write(tmp_path / "08.asf", _edit(lines, k, f"  length {value}")), k, "length unit")


def test_root_order_with_a_repeated_dof(tmp_path):
    """Issue case: 'order TX TX TZ ...' gave "'ty' is not in list" later."""
    lines = _asf_lines()
    k = _line_of(lines, "order")
    _refused(read_asf, _write(tmp_path / "08.asf", _edit(lines, k, "   order TX TX TZ RX RY RZ")), k, "root order", "once")


def test_asf_and_amc_with_a_bom_read_alike(tmp_path):
    """Issue case: an AMC with a byte-order mark was refused while an ASF with one was accepted."""
    asf = tmp_path / "08.asf"
    asf.write_bytes(b"\xef\xbb\xbf" + ASF.read_bytes())
    amc = tmp_path / "90_02.amc"
    amc.write_bytes(b"\xef\xbb\xbf" + ("\n".join(_amc_lines(12)) + "\n").encode())
    sk, sk0 = read_asf(asf), read_asf(ASF)
    assert list(sk.bones) == list(sk0.bones)
    m = read_amc(amc, sk)
    plain = tmp_path / "plain.amc"
    _write(plain, _amc_lines(12))
    m0 = read_amc(plain, sk0)
    assert m.num_frames == m0.num_frames == 12 and m.degrees
    for b in m0.values:
        np.testing.assert_array_equal(m.values[b], m0.values[b])


# ------------------------------------------------------------------ 3. the AMC


def test_nan_in_an_amc_root_line_is_refused_and_never_cached(tmp_path):
    """Issue case: one nan in a root line gave NaN rewards (terminated=False, unstable=False), and
    the broken reference was written to the on-disk cache."""
    from rfc_gym.mocap.reference import reference_cache_dir

    lines = _amc_lines()
    k = _line_of(lines, "root", _line_of(lines, "7"))  # frame 7's root line
    words = lines[k - 1].split()
    words[2] = "nan"
    bad = _edit(lines, k, " ".join(words))
    path = _write(tmp_path / "90_02.amc", bad)
    _refused(lambda p: read_amc(p, read_asf(ASF)), path, k, "'nan'", "root")
    cache = reference_cache_dir()
    before = set(cache.glob("*")) if cache.is_dir() else set()
    with pytest.raises(MocapFormatError, match=rf"90_02.amc:{k}: "):
        _make_with(tmp_path, amc=bad)
    after = set(cache.glob("*")) if cache.is_dir() else set()
    assert after == before


@pytest.mark.parametrize("value", ["inf", "1e400", "1e300"])
def test_huge_amc_values_are_refused(tmp_path, value):
    lines = _amc_lines()
    k = _line_of(lines, "lfemur", _line_of(lines, "3"))
    words = lines[k - 1].split()
    words[1] = value
    _refused(read_amc, _write(tmp_path / "x.amc", _edit(lines, k, " ".join(words))), k, repr(value))


def test_amc_without_root_lines(tmp_path):
    """Issue case: no 'root' lines gave KeyError: 'root' (the CLI printed "error: 'root'")."""
    lines = [line for line in _amc_lines() if not line.startswith("root ")]
    path = _write(tmp_path / "x.amc", lines)
    first_frame = _line_of(lines, "1")
    _refused(read_amc, path, first_frame, "root")
    _refused(lambda p: read_amc(p, read_asf(ASF)), path, first_frame, "root")


def test_bone_absent_from_every_frame(tmp_path):
    """Issue case: a bone missing from every frame silently got zero angles."""
    lines = [line for line in _amc_lines() if not line.startswith("lfemur ")]
    path = _write(tmp_path / "x.amc", lines)
    _refused(lambda p: read_amc(p, read_asf(ASF)), path, _line_of(lines, "1"), "lfemur", "every frame")


@pytest.mark.parametrize("number, words", [("-2", ("positive integer",)), ("2.0", ("positive integer",)),
                                           ("nan", ("positive integer",)), ("5", ("follows frame 1",))])
def test_bad_frame_numbers(tmp_path, number, words):
    """Issue case: frame-number lines '-2' or '2.0' were reported as a duplicate root bone;
    shuffled numbers were read in file order."""
    lines = _amc_lines()
    k = _line_of(lines, "2", _line_of(lines, "1"))
    assert lines[k - 1] == "2"
    _refused(read_amc, _write(tmp_path / "x.amc", _edit(lines, k, number)), k, *words)


def test_duplicate_and_shuffled_frames(tmp_path):
    lines = _amc_lines(4)
    f2, f3 = _line_of(lines, "2"), _line_of(lines, "3")
    frame2 = lines[f2 - 1 : f3 - 1]
    dup = lines[:f3 - 1] + frame2 + lines[f3 - 1:]  # frame 2 twice
    _refused(read_amc, _write(tmp_path / "d.amc", dup), f3, "follows frame 2")
    f4 = _line_of(lines, "4")
    shuffled = lines[:f2 - 1] + lines[f3 - 1 : f4 - 1] + frame2 + lines[f4 - 1:]  # 1, 3, 2, 4
    _refused(read_amc, _write(tmp_path / "s.amc", shuffled), f2, "frame number 3 follows frame 1")


# ------------------------------------------------------------------ 4. episode boundaries


def test_step_after_truncation_or_termination_needs_a_reset():
    """Issue case: stepping after truncation without reset raised IndexError."""
    env = gym.make(IMPLICIT, clip="cartwheel", termination_margin=100.0, disable_env_checker=True)
    n = env.unwrapped.reference.num_frames
    env.reset(seed=0, options={"start_frame": n - 3})
    zero = np.zeros(env.action_space.shape)
    assert env.step(zero)[3] is False
    assert env.step(zero)[3] is True  # frame n − 1: truncated
    with pytest.raises(ResetNeeded, match="truncated.*reset"):
        env.step(zero)
    env.reset(seed=0, options={"start_frame": 0})
    env.step(zero)  # a reset makes it usable again
    # Terminated by a fall (a margin below which the standing root already is).
    env = gym.make(IMPLICIT, clip="cartwheel", termination_margin=0.0, gain_multiplier=0.0, disable_env_checker=True)
    env.reset(seed=0, options={"start_frame": 0})
    for _ in range(n):
        term = env.step(zero)[2]
        if term:
            break
    assert term
    with pytest.raises(ResetNeeded, match="terminated"):
        env.step(zero)
    # Through gym.make, stepping before the first reset is refused as well (Gymnasium's wrapper).
    with pytest.raises(ResetNeeded):
        gym.make(IMPLICIT, clip="cartwheel").step(zero)


@pytest.mark.parametrize("value", [-1, 10**6, "LAST", "first", True, False, 1.0, np.float64(2), None])
def test_start_frame_option_is_checked(value):
    """Issue case: -1 accepted (reported as frame -1), 1000 → IndexError, the last frame accepted
    then IndexError, "first" → int() error, True taken as frame 1."""
    env = gym.make(IMPLICIT, clip="cartwheel", disable_env_checker=True)
    n = env.unwrapped.reference.num_frames
    v = n - 1 if value == "LAST" else value
    with pytest.raises(ValueError, match=rf'options\["start_frame"\] must be .random. or an integer frame index in \[0, {n - 2}\]'):
        env.reset(seed=0, options={"start_frame": v})
    with pytest.raises(ValueError, match=rf"start_frame must be .random. or an integer frame index in \[0, {n - 2}\]"):
        gym.make(IMPLICIT, clip="cartwheel", start_frame=v)
    venv = gym.make_vec(IMPLICIT, num_envs=2, vectorization_mode="vector_entry_point", clip="cartwheel")
    with pytest.raises(ValueError, match=r'options\["start_frame"\]'):
        venv.reset(seed=0, options={"start_frame": v})
    with pytest.raises(ValueError, match="start_frame"):
        venv.unwrapped.set_attr("start_frame", v)
    # The valid extremes work, and report themselves.
    for ok in (0, n - 2, np.int64(n - 2)):
        assert env.reset(seed=0, options={"start_frame": ok})[1]["frame"] == int(ok)
        assert venv.reset(seed=0, options={"start_frame": ok})[1]["frame"].tolist() == [int(ok)] * 2
    venv.close()


# ------------------------------------------------------------------ 7. settings


@pytest.mark.parametrize("kwarg, value", [
    ("gain_multiplier", math.nan), ("gain_multiplier", -1.0), ("residual_scale", math.nan),
    ("residual_scale", math.inf), ("termination_margin", math.nan), ("termination_margin", math.inf),
    ("init_noise", math.nan), ("init_noise", -1.0), ("init_noise", 4.0), ("frame_skip", 1.5), ("frame_skip", 0),
    ("frame_skip", True), ("contact_scale", -0.5), ("reference_target_scale", 0.0), ("obs_include_phase", "no"),
    ("kd_ratio", -0.1), ("kd_ratio", math.nan), ("termination_distance", 0.0), ("termination_distance", math.inf),
])
def test_meaningless_settings_are_refused(kwarg, value):
    with pytest.raises(ValueError, match=rf"^{kwarg} must be"):
        gym.make(IMPLICIT, clip="cartwheel", **{kwarg: value})


@pytest.mark.parametrize("defect", ["nan_quat", "jump"])
def test_reference_that_cannot_be_tracked_is_refused(defect):
    """A reference with a NaN (which would reach the rewards) or a jump beyond the simulation's
    bounds (which would make a reset's observation exceed them) is refused, by the constructor
    and by set_reference (the CVAE's windows)."""
    import dataclasses

    from rfc_gym.mocap.reference import load_reference

    good = load_reference("cartwheel", skeleton="08")
    if defect == "nan_quat":
        body_quat = good.body_quat.copy()
        body_quat[5, 3, 0] = np.nan
        bad = dataclasses.replace(good, body_quat=body_quat)
        words = "non-finite body_quat at frame 5"
    else:
        qvel = good.qvel.copy()
        qvel[7, 0] = 2000.0  # m/s: a 67 m jump of the root between two 30 Hz frames
        bad = dataclasses.replace(good, qvel=qvel)
        words = "frame 7 has a state beyond the simulation's bounds"
    with pytest.raises(ValueError, match=words):
        gym.make(IMPLICIT, reference=bad)
    env = gym.make(IMPLICIT, reference=good).unwrapped
    with pytest.raises(ValueError, match=words):
        env.set_reference(bad, 0)
    assert env.reference is good


def test_vector_env_set_attr_checked():
    venv = gym.make_vec(IMPLICIT, num_envs=2, vectorization_mode="vector_entry_point", clip="cartwheel")
    with pytest.raises(ValueError, match="init_noise must be"):
        venv.unwrapped.set_attr("init_noise", -1.0)
    n = venv.unwrapped.reference.num_frames
    for bad in ([0, n - 1], [-1, 0], [True, 0], "random"):
        with pytest.raises(ValueError, match="ref_index"):
            venv.unwrapped.set_attr("ref_index", bad)
    venv.unwrapped.set_attr("ref_index", [0, n - 2])
    venv.close()


def test_explicit_all_ones_ends_unstable_or_stays_bounded():
    """Issue case: Explicit with all-ones actions reached observation values ~3e5 unflagged.
    Every observation returned is within the documented bound (rfc_gym.envs.simulation:
    ‖qvel‖ ≤ 1000, ‖qpos[2:]‖ ≤ 1000, so no entry beyond 1000), and an episode whose state
    leaves it ends flagged unstable."""
    from rfc_gym.envs.simulation import MAX_QPOS_NORM, MAX_QVEL_NORM

    bound = max(MAX_QPOS_NORM, MAX_QVEL_NORM)
    assert bound == 1000.0
    for start in (0, 20):
        env = gym.make("RFCHumanoid-Explicit-v0", clip="cartwheel", start_frame=start, termination_margin=100.0)
        obs, _ = env.reset(seed=0)
        ones = np.ones(env.action_space.shape)
        while True:
            obs, r, term, trunc, info = env.step(ones)
            assert np.abs(obs).max() <= bound and math.isfinite(r)
            if term or trunc:
                break
        assert info["unstable"] or trunc  # (with today's scale it is unstable within a few steps)


def test_regularizer_twice_is_refused():
    from rfc_gym.sb3.vec_regularizer import VecResidualRegularizer
    from rfc_gym.wrappers import ResidualRegularizer
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = ResidualRegularizer(gym.make(IMPLICIT, clip="cartwheel"))
    with pytest.raises(ValueError, match="already has a ResidualRegularizer"):
        ResidualRegularizer(env)
    with pytest.raises(ValueError, match="already has a ResidualRegularizer"):
        ResidualRegularizer(gym.wrappers.TimeLimit(env, 10))
    venv = VecResidualRegularizer(DummyVecEnv([lambda: gym.make(IMPLICIT, clip="cartwheel")]))
    with pytest.raises(ValueError, match="already has a VecResidualRegularizer"):
        VecResidualRegularizer(venv)
    with pytest.raises(ValueError, match="sub-envs already have a ResidualRegularizer"):
        VecResidualRegularizer(DummyVecEnv([lambda: ResidualRegularizer(gym.make(IMPLICIT, clip="cartwheel"))]))


def test_two_recorders_on_one_file_are_refused(tmp_path):
    from rfc_gym.wrappers import RerunRecorder

    path = tmp_path / "run.rrd"
    first = RerunRecorder(gym.make(IMPLICIT, clip="cartwheel"), path)
    with pytest.raises(ValueError, match="already writing"):
        RerunRecorder(gym.make(IMPLICIT, clip="cartwheel"), tmp_path / "." / "run.rrd")
    first.close()
    second = RerunRecorder(gym.make(IMPLICIT, clip="cartwheel"), path)  # free again once closed
    second.reset(seed=0)
    second.close()
    assert path.stat().st_size > 0


# ------------------------------------------------------------------ 6. CLI


def _cli(argv, capsys) -> tuple[int, str]:
    try:
        rc = rfc_gym.cli.main([str(a) for a in argv])
    except SystemExit as exc:  # argparse errors exit with status 2 after printing the message
        rc = exc.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("command", [["view", "no-such-model.zip"], ["data", "view", "cartwheel"], ["model", "export"]])
@pytest.mark.parametrize("where", ["dir", "under_file", "empty"])
def test_cli_out_checked_before_any_work(tmp_path, capsys, command, where):
    """Issue case: --out a directory / under a file / empty raised a traceback (``view`` only after
    the rollout). The check is at parse time: ``view`` of a model that does not exist reports the
    --out problem, so it came before the model was looked at."""
    (tmp_path / "afile").write_text("x")
    suffix = ".xml" if command[0] == "model" else ".rrd"
    out = {"dir": tmp_path, "under_file": tmp_path / "afile" / f"x{suffix}", "empty": ""}[where]
    rc, err = _cli(command + ["--out", out], capsys)
    assert rc == 2
    assert "argument --out" in err and "Traceback" not in err
    assert {"dir": "is a folder", "under_file": "is a file", "empty": "empty path"}[where] in err


def test_cli_train_out_is_a_file(tmp_path, capsys):
    """Issue case: train --out afile → NotADirectoryError traceback."""
    (tmp_path / "afile").write_text("x")
    rc, err = _cli(["train", "--env", IMPLICIT, "--clip", "cartwheel", "--out", tmp_path / "afile"], capsys)
    assert rc == 2 and "is a file; it must be a folder" in err


def test_cli_unknown_env_kwarg_suggests_names(tmp_path, capsys):
    """Issue case: train --env-kwarg foo=1 → TypeError."""
    base = ["train", "--env", IMPLICIT, "--clip", "cartwheel", "--out", tmp_path / "r"]
    rc, err = _cli(base + ["--env-kwarg", "init_nosie=0.1"], capsys)
    assert rc == 2 and "init_nosie" in err and "did you mean init_noise" in err
    rc, err = _cli(base + ["--env-kwarg", "foo=1"], capsys)
    assert rc == 2 and "foo" in err and "residual_scale" in err  # lists the valid names
    rc, err = _cli(base + ["--env-kwarg", "clip=jump_kick"], capsys)
    assert rc == 2 and "--clip cartwheel and --env-kwarg clip=jump_kick disagree" in err
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_cli_mocap_errors_are_one_line(tmp_path, capsys):
    """Issue case: 'id 1e400' escaped the CLI as an OverflowError traceback."""
    lines = _asf_lines()
    k = _bone_line(lines, "lfemur", "id")
    path = _write(tmp_path / "08.asf", _edit(lines, k, "     id 1e400"))
    rc, err = _cli(["model", "export", "--out", tmp_path / "h.xml", "--skeleton", path], capsys)
    assert rc == 2
    assert err.startswith(f"rfc-gym: error: {path}:{k}: ") and "Traceback" not in err


def test_cli_unexpected_errors_are_one_line(monkeypatch, capsys):
    """Whatever a command raises ends as one line (exit 2), with the way to the traceback."""
    from rfc_gym.cli import train_cmd

    def boom(args):
        raise TypeError("something odd")

    monkeypatch.setattr(train_cmd, "cmd_train", boom)
    parser = rfc_gym.cli.build_parser()
    monkeypatch.setattr(rfc_gym.cli, "build_parser", lambda: parser)
    for action in parser._subparsers._group_actions[0].choices.values():
        if action.prog.endswith(" train"):
            action.set_defaults(func=boom)
    rc, err = _cli(["train", "--env", IMPLICIT, "--clip", "cartwheel"], capsys)
    assert rc == 2 and err.startswith("rfc-gym: error: TypeError: something odd") and "RFC_GYM_TRACEBACK" in err
    monkeypatch.setenv("RFC_GYM_TRACEBACK", "1")
    with pytest.raises(TypeError):
        rfc_gym.cli.main(["train", "--env", IMPLICIT, "--clip", "cartwheel"])


@pytest.mark.parametrize("value", ["1e400", "nan", "2.5", "0"])
def test_cli_sizes_are_whole_positive_numbers(tmp_path, capsys, value):
    """``--timesteps 1e400`` raised an OverflowError traceback out of argparse."""
    rc, err = _cli(["train", "--env", IMPLICIT, "--clip", "cartwheel", "--out", tmp_path / "r", "--timesteps", value], capsys)
    assert rc == 2 and "argument --timesteps: must be a whole number >= 1" in err


def test_cli_unreadable_config(tmp_path, capsys):
    bad = tmp_path / "ppo.yml"
    bad.write_bytes(b"\xd0\xff: [unclosed")
    rc, err = _cli(["train", "--env", IMPLICIT, "--clip", "cartwheel", "--out", tmp_path / "r", "--config", bad], capsys)
    assert rc == 2 and f"cannot read the hyper-parameter YAML {bad}" in err
