"""Shared fixtures: an isolated XDG cache for the whole session, the CMU files of /work/shared, and
an *independent* minimal Acclaim (ASF/AMC) reader and forward kinematics used as the reference the
package's parsers, humanoid and reference motions are checked against.

The independent code below deliberately shares nothing with ``rfc_gym`` (its own parsing, its own
rotation matrices, its own Y-up → Z-up map), so that a test comparing the two is a real check.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

# Headless test runs render through MuJoCo's EGL backend (Mesa's libEGL) unless told otherwise;
# MUJOCO_GL must be set before MuJoCo is first imported. Render tests skip, saying why, where no
# backend works (tests/envs/test_render.py: gl_problem).
if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and "MUJOCO_GL" not in os.environ:
    import ctypes.util

    if ctypes.util.find_library("EGL") is not None:
        os.environ["MUJOCO_GL"] = "egl"

SHARED = Path("/work/shared/cmu_mocap")
SKELETON_08 = SHARED / "subjects" / "08" / "08.asf"

#: Clip name → CMU id, written out by hand from the project brief.
CLIP_IDS = {
    "ballet1": "05_06", "ballet2": "05_07", "ballet3": "05_13", "backflip": "88_01",
    "cartwheel": "90_02", "jump_kick": "90_05", "side_flip": "90_08", "handspring": "90_11",
}

#: Capture rate (fps) and the original RFC segment (first, last 30 Hz frames, both inclusive) of
#: each clip, written out from the original release's data conversion.
SEGMENTS = {
    "ballet1": (120, 0, 175), "ballet2": (120, 0, 297), "ballet3": (120, 68, 249),
    "backflip": (60, 0, 100), "cartwheel": (120, 66, 150), "jump_kick": (120, 20, 128),
    "side_flip": (60, 75, 150), "handspring": (60, 0, 89),
}

#: ASF length unit: one file unit is 1/0.45 inch (CMU's ``:units length 0.45``).
INCH_M = 0.0254
CMU_LENGTH_UNIT = 0.45


def amc_path(cmu_id: str) -> Path:
    return SHARED / "subjects" / cmu_id.split("_")[0] / f"{cmu_id}.amc"


@pytest.fixture(scope="session", autouse=True)
def _session_xdg_cache(tmp_path_factory):
    """Every cache write of the session goes to a temporary folder, never ~/.cache."""
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("xdg_cache"))
    yield
    if old is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = old


@pytest.fixture(scope="session")
def cmu_env():
    """RFC_GYM_DATA_DIR → /work/shared/cmu_mocap, downloads off, for the rest of the session
    (tests that need other settings monkeypatch over it; their changes are undone afterwards)."""
    if not SHARED.is_dir():
        pytest.skip("CMU files of /work/shared not available")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RFC_GYM_DATA_DIR", str(SHARED))
        mp.setenv("RFC_GYM_OFFLINE", "1")
        yield SHARED


# ------------------------------------------------------------------------ independent Acclaim


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    """Acclaim ``XYZ`` Euler rotation: x applied first, so Rz · Ry · Rx."""
    return _rz(rz) @ _ry(ry) @ _rx(rx)


def to_mujoco(v: np.ndarray) -> np.ndarray:
    """ASF Y-up (x, y, z) → MuJoCo Z-up (z, x, y); works on (..., 3)."""
    v = np.asarray(v)
    return np.stack([v[..., 2], v[..., 0], v[..., 1]], axis=-1)


def rot_to_mujoco(r: np.ndarray) -> np.ndarray:
    """A rotation matrix in ASF axes expressed in MuJoCo axes (P · R · Pᵀ)."""
    p = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return p @ r @ p.T


@dataclass
class MiniBone:
    name: str
    direction: np.ndarray
    length: float
    axis_deg: np.ndarray
    axis_order: str
    dofs: list[str] = field(default_factory=list)
    limits_deg: list[tuple[float, float]] = field(default_factory=list)
    parent: str | None = None
    children: list[str] = field(default_factory=list)


@dataclass
class MiniASF:
    length_unit: float
    root_order: list[str]
    root_axis: str
    bones: dict[str, MiniBone]

    @property
    def to_m(self) -> float:
        return INCH_M / self.length_unit


def mini_parse_asf(text: str) -> MiniASF:
    """A deliberately small ASF reader: only what the CMU files use."""
    section = None
    bones: dict[str, MiniBone] = {}
    length_unit, root_order, root_axis = 1.0, [], "XYZ"
    block: list[str] | None = None
    in_hier = False
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith(":"):
            section = line.split()[0]
            continue
        words = line.split()
        if section == ":units" and words[0] == "length":
            length_unit = float(words[1])
        elif section == ":root" and words[0].lower() == "order":
            root_order = [w.lower() for w in words[1:]]
        elif section == ":root" and words[0].lower() == "axis":
            root_axis = words[1].upper()
        elif section == ":bonedata":
            if words[0] == "begin":
                block = []
            elif words[0] == "end":
                fields: dict[str, list[str]] = {}
                for entry in block:
                    key, *vals = entry.split()
                    if key.startswith("("):  # a limits pair continued on its own line
                        fields["limits"] += [key, *vals]
                    else:
                        fields[key] = vals
                lims = re.findall(r"\(\s*(\S+)\s+(\S+)\s*\)", " ".join(fields.get("limits", [])))
                name = fields["name"][0]
                bones[name] = MiniBone(
                    name=name,
                    direction=np.array([float(x) for x in fields["direction"]]),
                    length=float(fields["length"][0]),
                    axis_deg=np.array([float(x) for x in fields["axis"][:3]]),
                    axis_order=fields["axis"][3],
                    dofs=fields.get("dof", []),
                    limits_deg=[(float(a), float(b)) for a, b in lims],
                )
                block = None
            else:
                block.append(line)
        elif section == ":hierarchy":
            if words[0] == "begin":
                in_hier = True
            elif words[0] == "end":
                in_hier = False
            elif in_hier:
                for kid in words[1:]:
                    bones[kid].parent = words[0]
                    if words[0] in bones:
                        bones[words[0]].children.append(kid)
    return MiniASF(length_unit, root_order, root_axis, bones)


def mini_parse_amc(text: str) -> list[dict[str, list[float]]]:
    """Frames of an AMC file, one dict bone → raw values per frame. Independent of the frame
    numbers: every 'root' line (the first bone of each CMU frame) opens a new frame."""
    frames: list[dict[str, list[float]]] = []
    for raw in text.splitlines():
        words = raw.split()
        if not words or words[0].startswith(("#", ":")) or words[0].isdigit():
            continue
        if words[0] == "root":
            frames.append({})
        frames[-1][words[0]] = [float(w) for w in words[1:]]
    return frames


def acclaim_fk(asf: MiniASF, root_values: list[float], angles_rad: dict[str, dict[str, float]]):
    """Acclaim forward kinematics in the ASF frame (Y-up), metres.

    :param root_values: the AMC root line (in ``asf.root_order``; translations in file units,
        rotations in degrees).
    :param angles_rad: bone → {dof: angle (rad)}; a missing bone or dof is 0.
    :returns: start, end (bone → point) and world rotation W (bone → 3×3) per bone, incl. "root".
    """
    rv = dict(zip(asf.root_order, root_values))
    assert asf.root_axis == "XYZ"
    root_pos = np.array([rv["tx"], rv["ty"], rv["tz"]]) * asf.to_m
    w = {"root": euler_xyz(*(math.radians(rv[k]) for k in ("rx", "ry", "rz")))}
    start, end = {"root": root_pos}, {"root": root_pos}
    stack = [b.name for b in asf.bones.values() if b.parent == "root"]
    while stack:
        name = stack.pop()
        bone = asf.bones[name]
        assert bone.axis_order == "XYZ"
        c = euler_xyz(*np.radians(bone.axis_deg))
        a = angles_rad.get(name, {})
        m = euler_xyz(a.get("rx", 0.0), a.get("ry", 0.0), a.get("rz", 0.0))
        w[name] = w[bone.parent] @ c @ m @ c.T
        start[name] = end[bone.parent]
        d = bone.direction / np.linalg.norm(bone.direction)
        end[name] = start[name] + w[name] @ d * bone.length * asf.to_m
        stack.extend(bone.children)
    return start, end, w


@pytest.fixture(scope="session")
def acclaim():
    """The independent Acclaim helpers (see the module docstring)."""
    return SimpleNamespace(
        parse_asf=mini_parse_asf, parse_amc=mini_parse_amc, fk=acclaim_fk, euler_xyz=euler_xyz,
        to_mujoco=to_mujoco, rot_to_mujoco=rot_to_mujoco, amc_path=amc_path,
        clip_ids=CLIP_IDS, skeleton_08=SKELETON_08, shared=SHARED, segments=SEGMENTS,
    )


@pytest.fixture(scope="session")
def mini_asf08(cmu_env) -> MiniASF:
    return mini_parse_asf(SKELETON_08.read_text())


@pytest.fixture(scope="session")
def humanoid08(cmu_env):
    from rfc_gym.mocap.asf import read_asf
    from rfc_gym.mocap.humanoid import build_humanoid

    return build_humanoid(read_asf(SKELETON_08))


@pytest.fixture(scope="session")
def references(cmu_env):
    """Every registry clip's reference motion on skeleton 08 (computed once per session)."""
    from rfc_gym.mocap.reference import load_reference

    return {name: load_reference(name, skeleton="08") for name in CLIP_IDS}


# ------------------------------------------------------------------------ RL Zoo run

#: The env kwargs of the tiny RL Zoo run: a non-default clip and a different observation (no
#: phase), so a loader that ignored the run's args.yml would pick the wrong clip and fail on shapes.
ZOO_ENV_ID = "RFCHumanoid-Implicit-v0"
ZOO_KWARGS = {"clip": "jump_kick", "obs_include_phase": False}
ZOO_STEPS = 256


@pytest.fixture(scope="session")
def zoo_run(cmu_env, tmp_path_factory):
    """A real RL Zoo run of 256 samples (2 iterations of 128, one env), with an evaluation and a
    checkpoint every 128 steps (best_model.zip, rl_model_*_steps.zip) and TensorBoard logs.
    Returns the run folder ``logs/ppo/RFCHumanoid-Implicit-v0_1``."""
    import subprocess
    import sys

    pytest.importorskip("rl_zoo3")
    logs = tmp_path_factory.mktemp("zoo") / "logs"
    config = Path(__file__).resolve().parent.parent / "zoo_configs" / "ppo.yml"
    kwargs = [f"{k}:{v!r}" for k, v in ZOO_KWARGS.items()]
    cmd = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", ZOO_ENV_ID, "--gym-packages", "rfc_gym",
        "-conf", str(config), "--env-kwargs", *kwargs, "-n", str(ZOO_STEPS),
        "--hyperparams", "n_steps:128", "batch_size:64", "n_envs:1", "-f", str(logs), "--eval-freq", "128",
        "--eval-episodes", "1", "--n-eval-envs", "1", "--save-freq", "128", "--seed", "0", "-tb", str(logs / "tb"),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=logs.parent, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return logs / "ppo" / f"{ZOO_ENV_ID}_1"


# ------------------------------------------------------------------------ tiny training runs


def plain_config(folder) -> "Path":
    """The project's YAML with every entry's callbacks dropped (the same PPO, env kwargs and
    wrappers): for runs without periodic evaluation, which the Implicit recipe's residual budget
    needs."""
    import yaml

    from rfc_gym.sb3.recipe import find_config

    table = yaml.safe_load(find_config().read_text())
    path = Path(folder) / "plain_ppo.yml"
    path.write_text(yaml.safe_dump({k: {**v, "callback": None} for k, v in table.items()}))
    return path


def tiny_train_config(out, **kw):
    """A ``TrainConfig`` of the smallest real run: 2 envs × 16 steps per iteration (32 samples),
    mini-batch 32, a checkpoint every iteration, no TensorBoard, single-threaded, DummyVecEnv.
    Without evaluation (``eval_every=0``) and a config of its own it trains the project's
    recipe without its callbacks (:func:`plain_config`)."""
    from rfc_gym.sb3.train import TrainConfig

    if kw.get("eval_every") == 0 and kw.get("config") is None:
        kw["config"] = plain_config(Path(out).parent)

    base = dict(
        env_id="RFCHumanoid-Implicit-v0", clip="cartwheel", out_dir=out, n_envs=2, n_steps=16, batch_size=32,
        checkpoint_every=1, progress_bar=False, tensorboard=False, verbose=0, threads=1, update_threads=1,
        vec_env="dummy",
    )
    base.update(kw)
    return TrainConfig(**base)


def copy_run(run: Path, tmp_path: Path) -> Path:
    """A writable copy of a finished run folder (tests that damage a run work on a copy)."""
    import shutil

    dst = tmp_path / "run"
    shutil.copytree(run, dst)
    return dst
