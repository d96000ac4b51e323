"""MP4 videos of RFC humanoids: MuJoCo's offscreen OpenGL renderer + imageio-ffmpeg's encoder.

One frame per recorded state (the reset state, then one per env step), at ``1 / env.dt`` frames
per second (30 for the RFC envs), seen by the model's ``track`` camera (it follows the humanoid at
a fixed world orientation over a chequered floor, so travel shows; ``wide`` is a fixed wide shot;
see :mod:`rfc_gym.mocap.scene`). The frames are what ``render_mode="rgb_array"`` gives
(:mod:`rfc_gym.envs.rendering`): the reference pose as a translucent blue ghost, the residual
force / torque arrows, MuJoCo's contact points and force arrows, a caption (clip, frame, reward)
and a legend.

Requirements
------------
* **Encoder**: ``pip install "rfc_gym[video]"`` (``imageio-ffmpeg``: its PyPI wheel ships an
  ffmpeg binary, so no system ffmpeg is needed; ``imageio`` reads videos back).
* **OpenGL**: one of MuJoCo's offscreen backends, chosen with the ``MUJOCO_GL`` environment variable
  (or ``backend=``):

  ==========  ===================================================================================
  ``egl``     headless, hardware (NVIDIA driver) or Mesa software rendering. Debian / Ubuntu:
              ``apt-get install -y libegl1 libgl1-mesa-dri`` (Mesa's EGL + llvmpipe)
  ``osmesa``  headless, software only: ``apt-get install -y libosmesa6``
  ``glfw``    needs a display (``DISPLAY`` / ``WAYLAND_DISPLAY``): a desktop session or ``xvfb-run``
  ==========  ===================================================================================

  Unset ``MUJOCO_GL`` means ``glfw`` when a display exists, else ``egl``.

Headless machine (a server, CI, a container)::

    apt-get install -y libegl1 libgl1-mesa-dri      # or: libosmesa6, then MUJOCO_GL=osmesa
    pip install "rfc_gym[video]"
    MUJOCO_GL=egl rfc-gym view runs/cartwheel --out run.rrd --video run.mp4
    MUJOCO_GL=egl rfc-gym data view cartwheel --out clip.rrd --video clip.mp4

The file is written atomically (a temporary file next to it, renamed when the video is complete).
"""

from __future__ import annotations

import contextlib
import ctypes.util
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, SupportsFloat

import gymnasium as gym
import numpy as np

from rfc_gym._atomic import atomic_path
from rfc_gym.envs import rendering
from rfc_gym.mocap import scene

if TYPE_CHECKING:
    import mujoco
# mujoco is imported inside the functions: with MUJOCO_GL naming a backend whose library is
# missing, `import mujoco` itself fails, and mujoco_gl_problem() must be able to say so first.

__all__ = [
    "GL_BACKENDS", "VideoError", "CameraSettings", "has_display", "choose_gl_backend", "mujoco_gl_problem",
    "OffscreenRenderer", "Mp4Writer", "VideoRecorder", "write_reference_video",
]

#: MuJoCo's Linux OpenGL backends, and what each needs.
GL_BACKENDS: dict[str, str] = {
    "egl": "libEGL (Debian/Ubuntu: apt-get install -y libegl1 libgl1-mesa-dri; or an NVIDIA driver)",
    "osmesa": "libOSMesa (Debian/Ubuntu: apt-get install -y libosmesa6)",
    "glfw": "a display (DISPLAY or WAYLAND_DISPLAY; on a server: xvfb-run, or MUJOCO_GL=egl)",
}
#: Reference ghost colour in videos (RGBA in [0, 1]): the scheme's reference blue.
GHOST_RGBA = scene.REF_RGBA
#: Default frame size, pixels; MuJoCo's default offscreen buffer is 640 × 480.
DEFAULT_WIDTH = 640
DEFAULT_HEIGHT = 480
#: The encoder's block size: ffmpeg's H.264 wants sizes that are multiples of it.
MACRO_BLOCK = 16
#: Enough scene slots for a humanoid, its ghost and contact decorations.
MAX_SCENE_GEOMS = 2000
#: Headlight (the camera's own light) RGB intensities: the RFC models define no lights, and
#: MuJoCo's default headlight leaves the scene dim.
HEADLIGHT_AMBIENT = 0.35
HEADLIGHT_DIFFUSE = 0.75


class VideoError(RuntimeError):
    """A video cannot be made here; the message says what to install or set."""


@dataclass(frozen=True)
class CameraSettings:
    """The following camera: it looks at ``(root x, root y, lookat_height)`` from ``distance``.

    :ivar distance: m from the look-at point.
    :ivar azimuth: degrees about world +z (MuJoCo's convention: 90 looks along +y, i.e. at the
        humanoid's right side when it faces +x).
    :ivar elevation: degrees, negative looks down.
    :ivar lookat_height: m, world z of the look-at point (None: follow the root's height too).
    :ivar track_body: body id followed (1: the root of an RFC humanoid).
    """

    distance: float = 4.5
    azimuth: float = 120.0
    elevation: float = -12.0
    lookat_height: float | None = 0.9
    track_body: int = 1


def has_display() -> bool:
    """Whether an X11 or Wayland display is available to this process."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def choose_gl_backend(requested: str | None = None) -> str:
    """``requested``, else ``$MUJOCO_GL``, else ``glfw`` with a display and ``egl`` without."""
    backend = (requested or os.environ.get("MUJOCO_GL", "")).strip().lower()
    if not backend:
        return "glfw" if has_display() else "egl"
    if backend not in GL_BACKENDS:
        raise ValueError(
            f"unknown OpenGL backend {backend!r} (from {'backend=' if requested else 'MUJOCO_GL'}); "
            f"use one of {', '.join(GL_BACKENDS)}"
        )
    return backend


def _backend_help() -> str:
    return "; ".join(f"MUJOCO_GL={name} needs {need}" for name, need in GL_BACKENDS.items())


#: The shared library each headless backend loads (ctypes.util.find_library names).
_BACKEND_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}


def mujoco_gl_problem() -> str | None:
    """Why ``import mujoco`` would fail under the current ``MUJOCO_GL``, or None.

    MuJoCo loads the backend named by ``MUJOCO_GL`` when it is imported; if that backend's library
    is missing the import itself dies (e.g. ``'NoneType' object has no attribute 'glGetError'``
    for osmesa without libOSMesa). Checked before the first import; None once MuJoCo is loaded.
    """
    if "mujoco" in sys.modules:
        return None
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    lib = _BACKEND_LIBRARIES.get(backend)
    if lib is None or ctypes.util.find_library(lib) is not None:
        return None
    others = "; ".join(f"MUJOCO_GL={n} needs {need}" for n, need in GL_BACKENDS.items() if n != backend)
    return (
        f"MUJOCO_GL={backend} needs {GL_BACKENDS[backend]}, and lib{lib} is not installed, so MuJoCo "
        f"cannot be imported. Install it, or choose another backend: {others}"
    )


def _gl_context(backend: str, width: int, height: int) -> Any:
    """A current OpenGL context of ``backend`` (MuJoCo's own context classes)."""
    if backend == "glfw" and not has_display():
        # glfw without a display can abort the process instead of raising: refuse it up front.
        raise VideoError(
            "cannot render a video: MUJOCO_GL=glfw needs a display and none is set (DISPLAY / "
            f"WAYLAND_DISPLAY). On a headless machine use MUJOCO_GL=egl or osmesa: {_backend_help()}."
        )
    platform = os.environ.get("PYOPENGL_PLATFORM")
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.glfw import GLContext
        if platform is None:
            # mujoco.egl / mujoco.osmesa set it for PyOpenGL's import (done by now); keep it out
            # of the environment that child processes inherit.
            os.environ.pop("PYOPENGL_PLATFORM", None)
        ctx = GLContext(width, height)
        ctx.make_current()
    except Exception as exc:  # noqa: BLE001 - every backend fails differently (ImportError, OSError, …)
        raise VideoError(
            f"cannot render a video: OpenGL backend MUJOCO_GL={backend} failed "
            f"({type(exc).__name__}: {exc}). It needs {GL_BACKENDS[backend]}. Other backends: "
            f"{_backend_help()}. A process can use only one backend: set MUJOCO_GL before starting it."
        ) from exc
    return ctx


class OffscreenRenderer:
    """Render a model's state to RGB arrays with a root-following camera (see the module doc).

    :param backend: OpenGL backend (None: :func:`choose_gl_backend`).
    :raises VideoError: no working OpenGL backend (the message names what to install).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
        camera: CameraSettings | str = scene.TRACK_CAMERA,
        backend: str | None = None,
        contacts: bool = True,
    ) -> None:
        import mujoco

        buf_w, buf_h = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if not (0 < width <= buf_w and 0 < height <= buf_h):
            raise ValueError(
                f"video size {width}x{height} px does not fit the model's offscreen buffer {buf_w}x{buf_h}; "
                f"use a size up to {buf_w}x{buf_h} (or raise <visual><global offwidth/offheight> in the model)"
            )
        if width % MACRO_BLOCK or height % MACRO_BLOCK:
            raise ValueError(f"video size {width}x{height} px: both must be multiples of {MACRO_BLOCK} for H.264")
        rendering.set_contact_force_scale(model)
        self.model = model
        self.width, self.height = int(width), int(height)
        self.backend = choose_gl_backend(backend)
        self._ctx = _gl_context(self.backend, self.width, self.height)
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=MAX_SCENE_GEOMS)
        self._option = rendering._scene_option(contacts)
        self._perturb = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        camid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) if isinstance(camera, str) else -1
        if isinstance(camera, str) and camid < 0:
            # A model without the visual scene (rfc_gym.mocap.scene): the following free camera.
            camera = CameraSettings()
        self.camera_settings = camera if isinstance(camera, CameraSettings) else None
        if camid >= 0:
            self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._cam.fixedcamid = camid
        else:
            self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            self._cam.distance = camera.distance
            self._cam.azimuth = camera.azimuth
            self._cam.elevation = camera.elevation
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._pixels = np.empty((self.height, self.width, 3), dtype=np.uint8)

    def render(
        self,
        data: mujoco.MjData,
        ghost: mujoco.MjData | None = None,
        env: Any = None,
        recolor: tuple[float, float, float, float] | None = None,
        caption: list[str] | None = None,
    ) -> np.ndarray:
        """The frame of ``data`` (poses from its last ``mj_kinematics`` / step), (H, W, 3) uint8.

        :param ghost: a second state of the same model (e.g. the reference pose), drawn
            translucent (:data:`GHOST_RGBA`).
        :param env: an RFC env (unwrapped): its reference ghost, residual arrows and caption are
            drawn as ``render_mode="rgb_array"`` draws them (``ghost`` is then a scratch MjData).
        :param recolor: draw the model's moving geoms in this colour (the reference alone).
        :param caption: caption lines (with ``env``: :func:`rfc_gym.envs.rendering.caption_lines`).
        """
        import mujoco

        self._ctx.make_current()
        cs = self.camera_settings
        if cs is not None:
            target = np.asarray(data.xpos[cs.track_body], dtype=float)
            self._cam.lookat[:] = [target[0], target[1], target[2] if cs.lookat_height is None else cs.lookat_height]
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        if self.model.nlight == 0 and self._scene.nlight and self.model.vis.headlight.active:
            # A model without lights: brighten the headlight (light 0) in the scene, not the model.
            self._scene.lights[0].ambient[:] = HEADLIGHT_AMBIENT
            self._scene.lights[0].diffuse[:] = HEADLIGHT_DIFFUSE
        if recolor is not None:
            for i in range(self._scene.ngeom):
                g = self._scene.geoms[i]
                if g.category == mujoco.mjtCatBit.mjCAT_DYNAMIC.value:
                    g.rgba[:] = recolor
        if env is not None:
            rendering.decorate(env, self._scene, ghost, arrows=True)
            caption = rendering.caption_lines(env) if caption is None else caption
        elif ghost is not None:
            rendering.add_ghost(self.model, ghost, self._scene, GHOST_RGBA)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._con)
        # OpenGL's first row is the bottom one.
        image = np.flipud(self._pixels).copy()
        if caption:
            rendering.draw_caption(image, caption, legend=env is not None)
        return image

    def close(self) -> None:
        if self._ctx is not None:
            self._ctx.make_current()
            self._con.free()
            self._ctx.free()
            self._ctx = None

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Mp4Writer:
    """H.264 MP4 of RGB frames, written atomically: the file appears, complete, on :meth:`close`.

    :param fps: frames per second.
    :raises VideoError: imageio-ffmpeg is not installed (``pip install "rfc_gym[video]"``).
    """

    def __init__(self, path: str | os.PathLike, width: int, height: int, fps: float) -> None:
        try:
            import imageio_ffmpeg
        except ImportError as exc:
            raise VideoError(
                "cannot write an mp4: the encoder imageio-ffmpeg is not installed; "
                "pip install \"rfc_gym[video]\" (or pip install imageio-ffmpeg)"
            ) from exc
        self.path = Path(path)
        self.size = (int(width), int(height))
        self.frames = 0
        self._stack = contextlib.ExitStack()
        self._tmp = self._stack.enter_context(atomic_path(self.path, suffix=".mp4"))
        # The temporary name ends in .tmp, so the container is named explicitly.
        self._gen = imageio_ffmpeg.write_frames(
            str(self._tmp), self.size, fps=float(fps), codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=MACRO_BLOCK, output_params=["-f", "mp4"], ffmpeg_log_level="error",
        )
        self._gen.send(None)  # start ffmpeg

    def append(self, frame: np.ndarray) -> None:
        """Add one (H, W, 3) uint8 frame."""
        frame = np.ascontiguousarray(frame, dtype=np.uint8)
        if frame.shape != (self.size[1], self.size[0], 3):
            raise ValueError(f"frame of shape {frame.shape}, the video is {self.size[0]}x{self.size[1]} RGB")
        self._gen.send(frame)
        self.frames += 1

    def close(self, ok: bool = True) -> None:
        """Finish the file (``ok``) or throw it away (not ``ok``); the destination is then final."""
        if self._gen is None:
            return
        gen, self._gen = self._gen, None
        try:
            gen.close()  # waits for ffmpeg to finish the file
        except BaseException as exc:
            self._stack.__exit__(type(exc), exc, exc.__traceback__)
            raise
        if ok:
            self._stack.close()  # fsync + rename
        else:
            err = RuntimeError("video aborted")
            self._stack.__exit__(RuntimeError, err, None)  # removes the temporary file

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close(ok=exc_type is None)


class VideoRecorder(gym.Wrapper):
    """Render every state of an RFC env (reset + each step) into an mp4, with the reference ghost.

    The video is finished by :meth:`close` (or :meth:`finish`); frames are at ``1 / env.dt`` fps.
    Creating the wrapper checks the OpenGL backend and the encoder, so a missing one fails before
    any rollout.

    :param ghost: draw ``env.unwrapped.reference.qpos[ref_index]`` as a translucent ghost.
    """

    def __init__(
        self,
        env: gym.Env,
        path: str | os.PathLike,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
        ghost: bool = True,
        camera: CameraSettings | str = scene.TRACK_CAMERA,
        backend: str | None = None,
    ) -> None:
        import mujoco

        super().__init__(env)
        base = env.unwrapped
        self._renderer = OffscreenRenderer(base.model, width, height, camera, backend)
        try:
            self._writer = Mp4Writer(path, width, height, fps=1.0 / float(base.dt))
        except BaseException:
            self._renderer.close()
            raise
        self._ghost = mujoco.MjData(base.model) if ghost and getattr(base, "reference", None) is not None else None
        self.path = Path(path)

    @property
    def frames(self) -> int:
        return self._writer.frames

    def _frame(self) -> None:
        base = self.env.unwrapped
        self._writer.append(self._renderer.render(base.data, self._ghost, env=base))

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        out = self.env.reset(**kwargs)
        self._frame()
        return out

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        self._frame()
        return out

    def finish(self, ok: bool = True) -> None:
        """Write the video (``ok``) or discard it; the env stays open."""
        self._writer.close(ok)
        self._renderer.close()

    def close(self) -> None:
        self.finish()
        super().close()


def write_reference_video(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    path: str | os.PathLike,
    fps: float,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    camera: CameraSettings | str = scene.TRACK_CAMERA,
    backend: str | None = None,
    clip: str = "",
    first_frame: int = 0,
) -> int:
    """Render the poses ``qpos`` (T, nq) of ``model`` (kinematics only) to an mp4; returns T.

    The reference is drawn in the scheme's reference blue (:data:`rfc_gym.mocap.scene.REF_SOLID_RGBA`),
    with a caption naming ``clip`` and the frame (``first_frame + k``).
    """
    import mujoco

    qpos = np.asarray(qpos, dtype=float)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must be (T, {model.nq}) for this model, got {qpos.shape}")
    data = mujoco.MjData(model)
    last = first_frame + len(qpos) - 1
    with OffscreenRenderer(model, width, height, camera, backend, contacts=False) as renderer, \
            Mp4Writer(path, width, height, fps) as writer:
        for k, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)  # the track camera follows the COM
            mujoco.mj_camlight(model, data)
            caption = [f"{clip} reference  frame {first_frame + k}/{last}  t {(first_frame + k) / fps:.2f} s"]
            writer.append(renderer.render(data, recolor=scene.REF_SOLID_RGBA, caption=caption))
    return len(qpos)


def write_samples_video(
    samples: Any,
    path: str | os.PathLike,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    camera: CameraSettings | str = scene.TRACK_CAMERA,
    backend: str | None = None,
) -> int:
    """``rfc-gym cvae sample --out X.mp4``: each sampled continuation of a
    :class:`~rfc_gym.kinematic.samples.SampleSet` in turn, kinematics only, with the clip's own
    frames over the same span as the ghost; returns the number of video frames.

    A sample's first ``p`` frames are the observed ones (drawn in the reference blue), the rest
    its continuation (drawn in the sample's own colour); the caption says which, and the clip
    frame. Where the clip ends before a continuation, the ghost stays at the clip's last frame.
    """
    import mujoco

    from rfc_gym.mocap.reference import load_reference
    from rfc_gym.viz.recording import SAMPLE_PALETTE, reference_model

    model = reference_model(load_reference(samples.clip))
    qpos = np.asarray(samples.qpos, dtype=float)
    if qpos.ndim != 3 or qpos.shape[-1] != model.nq:
        raise ValueError(f"samples must have qpos (n, T, {model.nq}) for {samples.clip!r}'s humanoid, got {qpos.shape}")
    reference = np.asarray(samples.reference_qpos, dtype=float)
    past = len(samples.past_qpos)
    data, ghost = mujoco.MjData(model), mujoco.MjData(model)
    written = 0
    with OffscreenRenderer(model, width, height, camera, backend, contacts=False) as renderer, \
            Mp4Writer(path, width, height, samples.fps) as writer:
        for i, sample in enumerate(qpos):
            colour = SAMPLE_PALETTE[i % len(SAMPLE_PALETTE)]
            for k, q in enumerate(sample):
                data.qpos[:] = q
                ghost.qpos[:] = reference[min(k, len(reference) - 1)]
                mujoco.mj_kinematics(model, data)
                mujoco.mj_kinematics(model, ghost)
                mujoco.mj_comPos(model, data)  # the track camera follows the sample's COM
                mujoco.mj_camlight(model, data)
                observed = k < past
                frame = samples.start + k
                caption = [f"{samples.clip} CVAE sample {i + 1}/{len(qpos)}  frame {frame}  t {frame / samples.fps:.2f} s",
                           "observed" if observed else "proposed (ghost: the clip)"]
                writer.append(renderer.render(data, ghost=ghost, caption=caption,
                                              recolor=scene.REF_SOLID_RGBA if observed else colour))
                written += 1
    return written
