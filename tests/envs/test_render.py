"""Rendering per Gymnasium's conventions, the visual scene, and the one colour scheme.

Pixels are checked against positions projected independently here (pinhole camera from MuJoCo's
camera pose and fovy, NumPy), colours against the scheme's RGBA; the scene decoration against an
MJCF stripped of it by hand (xml.etree). Headless: MuJoCo's EGL backend (conftest sets
MUJOCO_GL=egl where libEGL exists); the rendering tests skip, saying why, where none works.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import rfc_gym  # noqa: F401 - registers the ids
from rfc_gym.mocap import scene

W, H = 320, 240


def gl_problem() -> str | None:
    """None when MuJoCo's offscreen renderer works here, else why not."""
    if os.environ.get("MUJOCO_GL", "") in ("", "glfw") and not os.environ.get("DISPLAY"):
        return "no display and MUJOCO_GL is not egl/osmesa (install libegl1 libgl1-mesa-dri)"
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
    try:
        mujoco.Renderer(model, 16, 16).close()
    except Exception as exc:  # noqa: BLE001
        return f"{type(exc).__name__}: {exc}"
    return None


@pytest.fixture(scope="module")
def gl():
    why = gl_problem()
    if why is not None:
        pytest.skip(f"no OpenGL backend for offscreen rendering here: {why}")


def make(env_id: str = "RFCHumanoid-Implicit-v0", **kw) -> gym.Env:
    return gym.make(env_id, clip="cartwheel", render_mode="rgb_array", width=W, height=H, **kw)


def project(model: mujoco.MjModel, data: mujoco.MjData, cam: str, point: np.ndarray) -> tuple[int, int]:
    """Pixel (row, col) of a world point seen by a model camera (pinhole, MuJoCo's fovy = vertical)."""
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
    pos, rot = data.cam_xpos[cid], data.cam_xmat[cid].reshape(3, 3)
    local = rot.T @ (np.asarray(point) - pos)  # camera frame: x right, y up, looks along -z
    f = (H / 2) / math.tan(math.radians(model.cam_fovy[cid]) / 2)
    col = W / 2 + f * local[0] / -local[2]
    row = H / 2 - f * local[1] / -local[2]
    return int(round(row)), int(round(col))


def patch(image: np.ndarray, rc: tuple[int, int], r: int = 2) -> np.ndarray:
    return image[rc[0] - r : rc[0] + r + 1, rc[1] - r : rc[1] + r + 1].reshape(-1, 3).astype(float).mean(axis=0)


# ------------------------------------------------------------------------------ the scene


def strip_visuals(xml: str) -> str:
    """The MJCF without what add_visual_scene adds (lights, cameras, textures, materials, visual)."""
    root = ET.fromstring(xml)
    for parent in root.iter():
        for child in list(parent):
            if child.tag in ("light", "camera", "texture", "material", "visual"):
                parent.remove(child)
            elif child.tag == "geom":
                child.attrib.pop("material", None)
    for asset in root.findall("asset"):
        if len(asset) == 0:
            root.remove(asset)
    return ET.tostring(root, encoding="unicode")


def test_visual_scene_changes_no_physics(humanoid08) -> None:
    xml = humanoid08.spec.to_xml()
    root = ET.fromstring(xml)
    assert {c.get("name") for c in root.iter("camera")} == {scene.TRACK_CAMERA, scene.WIDE_CAMERA}
    assert len(list(root.iter("light"))) >= 1
    textures = {t.get("type") for t in root.iter("texture")}
    assert textures == {"2d", "skybox"}
    ground = next(g for g in root.iter("geom") if g.get("name") == "ground")
    assert ground.get("material") is not None
    # Both through the same MJCF text (to_xml rounds numbers), one without the decoration.
    bare = mujoco.MjModel.from_xml_string(strip_visuals(xml))
    dressed = mujoco.MjModel.from_xml_string(xml)
    assert bare.ncam == bare.nlight == bare.ntex == 0 and dressed.ncam == 2
    # Same trajectory under the same random controls: nothing the physics reads changed.
    rng = np.random.default_rng(0)
    datas = [mujoco.MjData(m) for m in (bare, dressed)]
    for _ in range(60):
        ctrl = rng.uniform(-1, 1, dressed.nu)
        for m, d in zip((bare, dressed), datas):
            d.ctrl[:] = ctrl
            mujoco.mj_step(m, d)
    np.testing.assert_array_equal(datas[0].qpos, datas[1].qpos)
    np.testing.assert_array_equal(datas[0].qvel, datas[1].qvel)


def test_exported_mjcf_has_lights_and_cameras(tmp_path: Path, cmu_env, capsys) -> None:
    from rfc_gym.cli import main

    out = tmp_path / "humanoid.xml"
    assert main(["model", "export", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert max(len(line) for line in printed.splitlines()) <= 80  # the tables fit a terminal
    assert "…" not in printed.replace(" … ", " ")  # nothing cut short (" … " separates ranges)
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.nlight >= 1 and model.ncam == 2 and model.ntex == 2
    assert main(["model", "export", "--out", str(tmp_path / "humanoid.txt")]) == 2
    assert "humanoid.xml" in capsys.readouterr().err


# ------------------------------------------------------------------------------ rgb_array


def test_metadata_and_render_mode_checks(cmu_env) -> None:
    env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel")
    base = env.unwrapped
    assert base.metadata["render_fps"] == 30 == round(1 / base.dt)
    assert set(base.metadata["render_modes"]) == {"rgb_array", "human"}
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", render_mode="ansi")


def test_human_mode_without_display_says_what_to_do(cmu_env, monkeypatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    from rfc_gym.envs.rendering import RenderError

    env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", render_mode="human")
    with pytest.raises(RenderError, match="display.*rgb_array"):
        env.reset(seed=0)  # human mode renders on reset (Gymnasium's convention)
    env.close()


def test_rgb_array_shows_humanoid_and_ghost_in_their_colours(gl, cmu_env) -> None:
    env = make()
    base = env.unwrapped
    env.reset(seed=0, options={"start_frame": 0})
    frame = base.ref_index
    # Move the simulated humanoid 1.2 m along world x (the reference stays), so the two separate.
    qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
    qpos[0] += 1.2
    base.sim.set_state(qpos, qvel)
    image = env.render()
    assert image.shape == (H, W, 3) and image.dtype == np.uint8
    # Where the simulated chest and the reference chest project, the colours are the scheme's.
    chest = mujoco.mj_name2id(base.model, mujoco.mjtObj.mjOBJ_BODY, "thorax")
    ghost = mujoco.MjData(base.model)
    ghost.qpos[:] = base.reference.qpos[frame]
    mujoco.mj_kinematics(base.model, ghost)
    sim_px = patch(image, project(base.model, base.data, "track", base.data.xpos[chest]))
    ref_px = patch(image, project(base.model, base.data, "track", ghost.xpos[chest]))
    assert sim_px[0] > sim_px[2] + 30, sim_px  # orange: red well above blue
    assert ref_px[2] > ref_px[0] + 30, ref_px  # blue ghost
    env.close()


def test_rgb_array_draws_residual_arrows_and_caption(gl, cmu_env) -> None:
    from rfc_gym.envs.rendering import FrameRenderer

    def red_mask(img: np.ndarray) -> np.ndarray:
        r, g, b = (img[..., i].astype(int) for i in range(3))
        return (r > 150) & (g < 90) & (b < 90)

    def red_pixels(img: np.ndarray) -> int:
        return int(red_mask(img).sum())

    env = make(residual_scale=400.0)
    base = env.unwrapped
    # A full root force (400 N → a 0.8 m arrow) along the heading axis that is closest to world x,
    # so the arrow lies across the track camera's view (it looks along world +y).
    best = None
    for axis in (0, 1):
        env.reset(seed=0, options={"start_frame": 10})
        action = np.zeros(env.action_space.shape, dtype=np.float32)
        action[base.num_joint_actions + axis] = 1.0
        _, reward, *_ = env.step(action)
        force, _, point = (np.array(a) for a in base.last_residual)
        if best is None or abs(force[0, 0]) > abs(best[1][0, 0]):
            best = (axis, force)
    if best[0] != axis:  # replay the better one
        env.reset(seed=0, options={"start_frame": 10})
        action[:] = 0
        action[base.num_joint_actions + best[0]] = 1.0
        _, reward, *_ = env.step(action)
    force, _, point = base.last_residual
    assert np.linalg.norm(force) == pytest.approx(base.sim.options.residual_scale, rel=1e-6)
    plain = FrameRenderer(base.model, W, H, arrows=False, caption=False)
    with_arrows = FrameRenderer(base.model, W, H, caption=False)
    try:
        a, b = plain.render(base), with_arrows.render(base)
        # The arrow: red pixels appear, around the projected midpoint of the force arrow.
        assert red_pixels(b) > red_pixels(a) + 20
        from rfc_gym.envs.rendering import FORCE_SCALE

        # Drawn from the application point to point + force × FORCE_SCALE (1 m per 500 N): the red
        # pixels' horizontal extent matches the projected ends (the arrow lies across the view).
        start = project(base.model, base.data, "track", point[0])
        tip = project(base.model, base.data, "track", point[0] + force[0] * FORCE_SCALE)
        rows, cols = np.nonzero(red_mask(b) & ~red_mask(a))
        near = np.abs(rows - (start[0] + tip[0]) / 2) < 12
        lo, hi = sorted((start[1], tip[1]))
        assert hi - lo > 30  # a long arrow in pixels
        # (8 px: the arrow starts inside the torso, which hides its first pixels, and its cone's tip
        # is thinner than the red mask's threshold.)
        assert cols[near].max() == pytest.approx(hi, abs=8) or cols[near].min() == pytest.approx(lo, abs=8)
        # The torso hides up to a third of the arrow from this camera at this frame.
        assert (cols[near].max() - cols[near].min()) == pytest.approx(hi - lo, rel=0.35)
        # The caption names the clip, the frame and the last reward, top left.
        from rfc_gym.envs.rendering import caption_lines

        lines = caption_lines(base)
        assert "cartwheel" in lines[0] and f"frame {base.ref_index}/" in lines[0]
        assert f"{reward:.3f}" in lines[1]
        captioned = env.render()
        assert np.abs(captioned[: H // 6, : W // 2].astype(int) - b[: H // 6, : W // 2].astype(int)).max() > 100
    finally:
        plain.close()
        with_arrows.close()
        env.close()


def test_record_video_wrapper_headless(gl, cmu_env, tmp_path: Path) -> None:
    pytest.importorskip("moviepy", reason="gymnasium's RecordVideo needs moviepy (pip install 'rfc_gym[zoo]')")
    imageio = pytest.importorskip("imageio")
    from gymnasium.wrappers import RecordVideo

    steps = 6
    env = RecordVideo(make(), str(tmp_path / "videos"), episode_trigger=lambda k: True, disable_logger=True)
    env.reset(seed=0, options={"start_frame": 0})
    for _ in range(steps):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert len(env.recorded_frames) == steps + 1  # the reset, then one per step
    assert all(f.shape == (H, W, 3) for f in env.recorded_frames)
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    with imageio.get_reader(video, format="FFMPEG") as reader:
        frames = [np.asarray(f) for f in reader]
    # moviepy's writer can drop the last frame of a short clip (its duration rounding).
    assert steps <= len(frames) <= steps + 1
    assert frames[0].shape == (H, W, 3) and frames[0].std() > 10


# ------------------------------------------------------------------------------ one colour scheme


def test_one_colour_scheme_everywhere(tmp_path: Path, cmu_env, humanoid08) -> None:
    from rfc_gym.cli import main
    from rfc_gym.viz import rerun_log as rl
    from rfc_gym.viz import video
    from rrd import read_rrd, static_value

    assert rl.GHOST_RGBA == video.GHOST_RGBA == scene.REF_RGBA
    assert rl.RESIDUAL_FORCE_RGBA == scene.RESIDUAL_FORCE_RGBA
    # The humanoid's own colour is the simulated colour (the MuJoCo renders and rerun's sim use it).
    model = humanoid08.model
    capsule_rgba = {tuple(np.round(model.geom_rgba[g].astype(float), 3).tolist()) for g in range(model.ngeom)
                    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE}
    assert capsule_rgba == {tuple(np.round(scene.SIM_RGBA, 3).tolist())}
    # `data view` draws the reference in the reference blue, as `view` draws its ghost.
    out = tmp_path / "clip.rrd"
    assert main(["data", "view", "cartwheel", "--out", str(out), "--max-frames", "2"]) == 0
    colors = static_value(read_rrd(out), "world/ref/geoms/capsules", "Capsules3D:colors")
    want = [round(c * 255) for c in scene.REF_SOLID_RGBA]
    packed = (want[0] << 24) | (want[1] << 16) | (want[2] << 8) | want[3]
    assert {int(c) for c in colors} == {packed}


def test_vector_envs_and_render_mode(gl, cmu_env) -> None:
    # SyncVectorEnv renders each sub-env; the fast vector env refuses render_mode, saying what works.
    venv = gym.make_vec("RFCHumanoid-Implicit-v0", num_envs=2, vectorization_mode="sync", clip="cartwheel",
                        render_mode="rgb_array", width=W, height=H)
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == 2 and all(f.shape == (H, W, 3) for f in frames)
    venv.close()
    with pytest.raises(ValueError, match="vectorization_mode='sync'"):
        gym.make_vec("RFCHumanoid-Implicit-v0", num_envs=2, vectorization_mode="vector_entry_point", clip="cartwheel",
                     render_mode="rgb_array")
