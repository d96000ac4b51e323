"""Rendering of RFC humanoid envs, per Gymnasium's conventions (``render_mode``).

* ``"rgb_array"``: :class:`FrameRenderer`, MuJoCo's offscreen renderer (:class:`mujoco.Renderer`)
  → an (H, W, 3) uint8 frame of the simulated humanoid (:data:`~rfc_gym.mocap.scene.SIM_RGBA`),
  the reference pose of the current frame as a translucent ghost
  (:data:`~rfc_gym.mocap.scene.REF_RGBA`), the residual force (red) and torque (purple) arrows of
  the last step at their application points, MuJoCo's contact points and contact force arrows,
  and a caption (clip, frame, reward, legend). Headless machines need an offscreen OpenGL
  backend: ``MUJOCO_GL=egl`` (Debian/Ubuntu: ``apt-get install libegl1 libgl1-mesa-dri``) or
  ``MUJOCO_GL=osmesa`` (``libosmesa6``), set before MuJoCo is imported.
* ``"human"``: :class:`HumanViewer`, MuJoCo's passive viewer (:func:`mujoco.viewer.launch_passive`)
  with the same ghost and arrows; needs a display, and says so clearly where none exists.

The scene itself (chequered floor, sky, lights, the ``track`` and ``wide`` cameras) is part of the
humanoid model: :func:`rfc_gym.mocap.scene.add_visual_scene`.

Arrow lengths: :data:`FORCE_SCALE` m per N and :data:`TORQUE_SCALE` m per N·m, the rerun log's
defaults (:mod:`rfc_gym.viz.rerun_log`), so a video and a recording of the same rollout agree.
"""

from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING, Any

import numpy as np

from rfc_gym.mocap import scene

if TYPE_CHECKING:
    import mujoco

__all__ = [
    "RENDER_MODES", "FORCE_SCALE", "TORQUE_SCALE", "CONTACT_FORCE_SCALE", "RenderError", "has_display", "FrameRenderer",
    "HumanViewer", "make_renderer",
]

RENDER_MODES = ("rgb_array", "human")
#: Arrow length per unit of residual force / torque (m per N, m per N·m); rerun's defaults.
FORCE_SCALE = 1.0 / 500.0
TORQUE_SCALE = 1.0 / 100.0
#: MuJoCo 4.0.1's renderer draws an mjGEOM_ARROW of ``size[2]`` = L only L / 2 long (measured: a
#: capsule connector between the same points spans them, the arrow half; tests/envs/test_render.py
#: checks drawn lengths against a projection), so arrows are given twice their vector.
ARROW_DRAW_FACTOR = 2.0
#: Contact force arrows (MuJoCo's own, mjVIS_CONTACTFORCE), m per N, also rerun's: a landing's
#: ~700 N per contact point is 0.35 m, inside a frame that shows the body whole.
CONTACT_FORCE_SCALE = 1.0 / 2000.0
#: Shaft radius of the residual arrows, m.
ARROW_WIDTH = 0.03
#: Scene slots: two humanoids (~40 geoms each), contacts and arrows fit many times over.
MAX_GEOMS = 2000


class RenderError(RuntimeError):
    """Rendering is not possible here; the message says what to install or set."""


def has_display() -> bool:
    """Whether an X11 or Wayland display is available to this process."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _gl_help() -> str:
    return (
        "on a headless machine set MUJOCO_GL=egl (Debian/Ubuntu: apt-get install -y libegl1 "
        "libgl1-mesa-dri) or MUJOCO_GL=osmesa (apt-get install -y libosmesa6) before Python starts"
    )


def set_contact_force_scale(model: mujoco.MjModel) -> None:
    """MuJoCo draws a contact force f as an arrow of ``f × vis.map.force / stat.meanmass`` m; make
    that :data:`CONTACT_FORCE_SCALE` m per N (a visual setting of the model; physics untouched)."""
    model.vis.map.force = float(model.stat.meanmass) * CONTACT_FORCE_SCALE * ARROW_DRAW_FACTOR


def _scene_option(contacts: bool) -> mujoco.MjvOption:
    import mujoco

    opt = mujoco.MjvOption()
    opt.flags[mujoco.mjtVisFlag.mjVIS_CONTACTPOINT] = contacts
    opt.flags[mujoco.mjtVisFlag.mjVIS_CONTACTFORCE] = contacts
    return opt


def add_ghost(model: mujoco.MjModel, ghost: mujoco.MjData, scn: mujoco.MjvScene, rgba=scene.REF_RGBA) -> None:
    """Append the moving geoms of ``ghost`` (a pose of ``model``, kinematics current) to ``scn`` in ``rgba``."""
    import mujoco

    first = scn.ngeom
    opt = mujoco.MjvOption()
    # Only the dynamic category: one floor is enough.
    mujoco.mjv_addGeoms(model, ghost, opt, mujoco.MjvPerturb(), mujoco.mjtCatBit.mjCAT_DYNAMIC.value, scn)
    for i in range(first, scn.ngeom):
        g = scn.geoms[i]
        g.rgba[:] = rgba
        g.segid = -1  # no selection / segmentation id: it is not part of the simulated model


def add_arrows(scn: mujoco.MjvScene, origins: np.ndarray, vectors: np.ndarray, rgba, width: float = ARROW_WIDTH) -> int:
    """Append one arrow per row (``origins`` + ``vectors``, world m) to ``scn``; returns how many.

    Arrows shorter than 1 mm are skipped; rows beyond the scene's capacity are dropped.
    """
    import mujoco

    n = 0
    for p, v in zip(np.asarray(origins, dtype=float).reshape(-1, 3), np.asarray(vectors, dtype=float).reshape(-1, 3)):
        if not np.all(np.isfinite(v)) or float(np.linalg.norm(v)) < 1e-3 or scn.ngeom >= scn.maxgeom:
            continue
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.zeros(9),
                            np.asarray(rgba, dtype=np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, width, p, p + ARROW_DRAW_FACTOR * v)
        g.segid = -1
        scn.ngeom += 1
        n += 1
    return n


def _reference_pose(env: Any, ghost: mujoco.MjData) -> bool:
    """Put ``env``'s current reference frame into ``ghost`` (kinematics); False if it has none."""
    import mujoco

    ref = getattr(env, "reference", None)
    if ref is None:
        return False
    qpos = np.asarray(ref.qpos)
    ghost.qpos[:] = qpos[min(max(int(env.ref_index), 0), len(qpos) - 1)]
    mujoco.mj_kinematics(env.model, ghost)
    return True


def decorate(env: Any, scn: mujoco.MjvScene, ghost: mujoco.MjData | None, arrows: bool) -> None:
    """Ghost (the reference frame ``env.ref_index``) and the last step's residual arrows."""
    if ghost is not None and _reference_pose(env, ghost):
        add_ghost(env.model, ghost, scn)
    last = getattr(env, "last_residual", None)
    if arrows and last is not None:
        force, torque, point = last
        add_arrows(scn, point, np.asarray(force) * FORCE_SCALE, scene.RESIDUAL_FORCE_RGBA)
        add_arrows(scn, point, np.asarray(torque) * TORQUE_SCALE, scene.RESIDUAL_TORQUE_RGBA)


def caption_lines(env: Any) -> list[str]:
    """The caption's text: clip, frame / last frame, time (s), last reward."""
    ref = getattr(env, "reference", None)
    clip = getattr(ref, "clip_name", "?")
    frames = int(getattr(ref, "num_frames", 0))
    frame = int(getattr(env, "ref_index", 0))
    t = frame * float(getattr(env, "dt", 1 / 30))
    reward = getattr(env, "last_reward", None)
    line = f"{clip}  frame {frame}/{max(frames - 1, 0)}  t {t:.2f} s"
    return [line, "reward " + ("–" if reward is None else f"{reward:.3f}")]


#: The legend: what each colour means.
LEGEND = (("simulated", scene.SIM_RGBA), ("reference", scene.REF_SOLID_RGBA),
          ("residual force", scene.RESIDUAL_FORCE_RGBA), ("residual torque", scene.RESIDUAL_TORQUE_RGBA),
          ("contact force", scene.CONTACT_NORMAL_RGBA), ("contact point", scene.CONTACT_POINT_RGBA))

_FONT_CACHE: dict[int, Any] = {}


def _font(size: int) -> Any:
    from PIL import ImageFont

    if size not in _FONT_CACHE:
        try:
            _FONT_CACHE[size] = ImageFont.load_default(size=size)
        except TypeError:  # Pillow < 10.1: a fixed bitmap font
            _FONT_CACHE[size] = ImageFont.load_default()
    return _FONT_CACHE[size]


def draw_caption(image: np.ndarray, lines: list[str], legend: bool = True) -> np.ndarray:
    """Draw ``lines`` top left and the legend (simulated / reference / residual) top right, in place.

    The legend's swatches are the scheme's colours (:mod:`rfc_gym.mocap.scene`), the ghost's
    blended onto white as the renderer blends it.
    """
    from PIL import Image, ImageDraw

    h, w = image.shape[:2]
    size = max(10, h // 32)
    font = _font(size)
    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil, "RGBA")
    pad = size // 2
    y = pad
    for line in lines:
        draw.text((pad + 1, y + 1), line, fill=(255, 255, 255, 255), font=font)
        draw.text((pad, y), line, fill=(20, 20, 20, 255), font=font)
        y += size + 2
    entries = LEGEND if legend else ()
    x0 = w - pad - max((draw.textlength(name, font=font) for name, _ in entries), default=0) - size - 4
    y = pad
    for name, rgba in entries:
        colour = tuple(int(round(255 * c)) for c in rgba[:3]) + (255,)
        draw.rectangle((x0, y + 2, x0 + size - 2, y + size), fill=colour, outline=(40, 40, 40, 255))
        draw.text((x0 + size + 3, y + 1), name, fill=(255, 255, 255, 255), font=font)
        draw.text((x0 + size + 2, y), name, fill=(20, 20, 20, 255), font=font)
        y += size + 2
    image[:] = np.asarray(pil)
    return image


class FrameRenderer:
    """``render_mode="rgb_array"``: frames of an RFC env through :class:`mujoco.Renderer`.

    :param model: the env's model (its visual scene: :func:`~rfc_gym.mocap.scene.add_visual_scene`).
    :param width, height: frame size, px (at most the model's offscreen buffer, 1920 × 1080).
    :param camera: a camera name of the model (``"track"``, ``"wide"``), an id, or -1 for MuJoCo's
        free camera.
    :param ghost, arrows, contacts, caption: draw the reference ghost, the residual arrows,
        MuJoCo's contact points and forces, the caption and legend.
    :raises RenderError: no usable OpenGL backend (the message says which to install).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = 640,
        height: int = 480,
        camera: str | int = scene.TRACK_CAMERA,
        ghost: bool = True,
        arrows: bool = True,
        contacts: bool = True,
        caption: bool = True,
    ) -> None:
        import mujoco

        if isinstance(camera, str) and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise ValueError(f"camera {camera!r} is not in the model; cameras: {names or 'none'} (or -1: free camera)")
        if sys.platform.startswith("linux") and os.environ.get("MUJOCO_GL", "").lower() in ("", "glfw") and not has_display():
            # glfw without a display can abort the process instead of raising.
            raise RenderError(f"render_mode='rgb_array' needs an OpenGL context and there is no display: {_gl_help()}.")
        try:
            self._renderer = mujoco.Renderer(model, height=int(height), width=int(width), max_geom=MAX_GEOMS)
        except ValueError:
            raise
        except Exception as exc:  # noqa: BLE001 - every GL backend fails differently
            raise RenderError(
                f"cannot create MuJoCo's offscreen renderer (MUJOCO_GL={os.environ.get('MUJOCO_GL', 'unset')}: "
                f"{type(exc).__name__}: {exc}); {_gl_help()}."
            ) from exc
        set_contact_force_scale(model)
        self.model = model
        self.camera = camera
        self.caption = bool(caption)
        self.arrows = bool(arrows)
        self._option = _scene_option(contacts)
        self._ghost = mujoco.MjData(model) if ghost else None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), px."""
        return self._renderer.width, self._renderer.height

    def render(self, env: Any) -> np.ndarray:
        """The frame of ``env`` (an :class:`~rfc_gym.envs.humanoid_env.RFCHumanoidEnv`), (H, W, 3) uint8."""
        r = self._renderer
        r.update_scene(env.data, camera=self.camera, scene_option=self._option)
        decorate(env, r.scene, self._ghost, self.arrows)
        image = r.render()
        if self.caption:
            draw_caption(image, caption_lines(env))
        return image

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class HumanViewer:
    """``render_mode="human"``: MuJoCo's passive viewer on the env's own MjData, with the ghost
    and residual arrows in the viewer's user scene; :meth:`render` syncs it (call once per step).

    :raises RenderError: no display (with what to do instead).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        if not has_display():
            raise RenderError(
                "render_mode='human' opens MuJoCo's viewer and needs a display (DISPLAY / WAYLAND_DISPLAY "
                "are unset). On a headless machine use render_mode='rgb_array' with MUJOCO_GL=egl (videos: "
                "gymnasium.wrappers.RecordVideo, rl_zoo3.record_video), or python -m rl_zoo3.enjoy --no-render."
            )
        import mujoco
        import mujoco.viewer

        set_contact_force_scale(model)
        try:
            self._viewer = mujoco.viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
        except Exception as exc:  # noqa: BLE001
            raise RenderError(f"cannot open MuJoCo's viewer ({type(exc).__name__}: {exc}); on macOS run under mjpython.") from exc
        self._viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._viewer.cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, scene.TRACK_CAMERA)
        self._ghost = mujoco.MjData(model)

    def render(self, env: Any) -> None:
        v = self._viewer
        if not v.is_running():
            return
        with v.lock():
            v.user_scn.ngeom = 0
            decorate(env, v.user_scn, self._ghost, arrows=True)
        v.sync()

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None


def make_renderer(render_mode: str, model: mujoco.MjModel, data: mujoco.MjData, **kwargs: Any) -> FrameRenderer | HumanViewer:
    """The renderer of ``render_mode`` ("rgb_array": ``kwargs`` go to :class:`FrameRenderer`)."""
    if render_mode == "rgb_array":
        return FrameRenderer(model, **kwargs)
    if render_mode == "human":
        return HumanViewer(model, data)
    raise ValueError(f"render_mode must be one of {RENDER_MODES} or None, got {render_mode!r}")
