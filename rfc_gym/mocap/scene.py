"""The visual scene around the humanoid, and the one colour scheme every view uses.

:func:`add_visual_scene` decorates a :class:`mujoco.MjSpec` with what a person needs to read a
render: a chequered floor with a grid (the ground plane's material), a gradient skybox, a key and
a fill light, a larger offscreen buffer and two cameras:

* ``track`` — follows the centre of mass of the whole model (the humanoid: the ground has no
  mass) at a fixed world offset, looking along world +y, so the floor's chequers (0.5 m) move
  under the humanoid and show its travel; the clips travel mostly along world x.
* ``wide`` — a fixed world position 9 m back, turning to keep the root in view: the humanoid
  crosses the frame.

Visuals only: no body, joint, geom size, collision bit or option that the physics reads changes
(``tests/envs/test_render.py`` steps a model with and without the decoration and compares).

The colour scheme (RGBA in [0, 1]) is shared by the MuJoCo renders (``render_mode="rgb_array"``,
mp4 videos) and the rerun logs (:mod:`rfc_gym.viz.rerun_log`): the simulated humanoid is
:data:`SIM_RGBA` (warm orange), the reference :data:`REF_RGBA` (translucent blue) — in ``view``,
``data view``, rerun and videos alike.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported inside add_visual_scene: the colours must load without MuJoCo / OpenGL
    import mujoco

__all__ = [
    "SIM_RGBA", "REF_RGBA", "REF_SOLID_RGBA", "RESIDUAL_FORCE_RGBA", "RESIDUAL_TORQUE_RGBA",
    "CONTACT_POINT_RGBA", "CONTACT_NORMAL_RGBA", "CONTACT_FRICTION_RGBA", "FLOOR_RGB1", "FLOOR_RGB2",
    "TRACK_CAMERA", "WIDE_CAMERA", "OFFSCREEN_SIZE", "CHECKER_SIZE", "add_visual_scene",
]

#: The simulated humanoid (the capsules' own colour).
SIM_RGBA = (0.85, 0.6, 0.45, 1.0)
#: The reference motion, drawn as a translucent ghost next to the simulated humanoid.
REF_RGBA = (0.35, 0.6, 1.0, 0.35)
#: The reference when it is drawn alone (``rfc-gym data view``): the same blue, less translucent.
REF_SOLID_RGBA = (0.35, 0.6, 1.0, 0.8)
#: Residual force (red) and torque (purple) arrows.
RESIDUAL_FORCE_RGBA = (1.0, 0.15, 0.1, 1.0)
RESIDUAL_TORQUE_RGBA = (0.7, 0.2, 1.0, 1.0)
#: Contact points (yellow), normal forces (green) and friction forces (teal, away from the ghost's blue).
CONTACT_POINT_RGBA = (1.0, 0.85, 0.0, 1.0)
CONTACT_NORMAL_RGBA = (0.1, 0.8, 0.2, 1.0)
CONTACT_FRICTION_RGBA = (0.0, 0.7, 0.6, 1.0)
#: Floor chequers: two greys, light enough for the orange and the blue to stand out.
FLOOR_RGB1 = (0.82, 0.84, 0.86)
FLOOR_RGB2 = (0.62, 0.65, 0.68)
#: Grid lines on the chequers' edges.
GRID_RGB = (0.45, 0.47, 0.5)
#: Side of one chequer, m (texuniform: the texture's two-by-two tile spans 2 × this).
CHECKER_SIZE = 0.5
#: Camera names (``env.render()`` uses ``track`` unless told otherwise).
TRACK_CAMERA = "track"
WIDE_CAMERA = "wide"
#: Largest offscreen frame (width, height), px; MuJoCo's default buffer is 640 × 480.
OFFSCREEN_SIZE = (1920, 1080)


def add_visual_scene(spec: mujoco.MjSpec, ground: str = "ground", root_body: str = "root") -> mujoco.MjSpec:
    """Add floor texture, skybox, lights, cameras and visual settings to ``spec`` (in place).

    :param ground: name of the ground plane geom, which gets the chequered material (it must
        already be in ``spec``).
    :param root_body: body the ``wide`` camera keeps in view (may be added to ``spec`` later; names
        resolve when the spec compiles).
    :returns: ``spec``.
    """
    import mujoco

    geom = spec.geom(ground)
    if geom is None:
        raise ValueError(f"add_visual_scene: the spec has no geom named {ground!r}; add the ground plane first")

    tex = spec.add_texture()
    tex.name = "rfc_floor"
    tex.type = mujoco.mjtTexture.mjTEXTURE_2D
    tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    tex.rgb1, tex.rgb2 = FLOOR_RGB1, FLOOR_RGB2
    tex.mark = mujoco.mjtMark.mjMARK_EDGE
    tex.markrgb = GRID_RGB
    tex.width = tex.height = 512
    mat = spec.add_material()
    mat.name = "rfc_floor"
    textures = list(mat.textures)
    textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    mat.textures = textures
    mat.texuniform = True
    # A 2 × 2 chequer tile per texture repeat: 1 / (2 × CHECKER_SIZE) repeats per metre.
    mat.texrepeat = (1.0 / (2 * CHECKER_SIZE), 1.0 / (2 * CHECKER_SIZE))
    mat.reflectance = 0.0
    geom.material = mat.name
    # MuJoCo renders a material's colour only where the geom keeps the default rgba.
    geom.rgba = (0.5, 0.5, 0.5, 1.0)

    sky = spec.add_texture()
    sky.name = "rfc_sky"
    sky.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1, sky.rgb2 = (0.55, 0.7, 0.9), (0.95, 0.97, 1.0)
    sky.width = sky.height = 256

    # A spot light above the humanoid, following it (trackcom), casts its shadow straight down:
    # the shadow shows height above the floor in flips. A directional fill light lifts the rest.
    key = spec.worldbody.add_light()
    key.name = "key"
    key.type = mujoco.mjtLightType.mjLIGHT_SPOT
    key.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
    key.pos = (0.0, -1.0, 5.0)
    key.dir = (0.0, 0.2, -1.0)
    key.cutoff = 50.0
    key.exponent = 1.0
    key.diffuse = (0.75, 0.75, 0.75)
    key.specular = (0.15, 0.15, 0.15)
    key.castshadow = True
    fill = spec.worldbody.add_light()
    fill.name = "fill"
    fill.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    fill.dir = (-0.4, -0.6, -0.6)
    fill.pos = (0.0, 0.0, 6.0)
    fill.diffuse = (0.3, 0.3, 0.3)
    fill.specular = (0.0, 0.0, 0.0)
    fill.castshadow = False
    spec.visual.headlight.ambient = (0.3, 0.3, 0.3)
    spec.visual.headlight.diffuse = (0.25, 0.25, 0.25)
    spec.visual.headlight.specular = (0.0, 0.0, 0.0)

    # trackcom in the world body: a fixed world-frame offset from the whole model's COM, which is
    # the humanoid's (the ground plane is massless). Looks along +y, 15° down.
    track = spec.worldbody.add_camera()
    track.name = TRACK_CAMERA
    track.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
    track.pos = (0.0, -4.5, 2.2)
    track.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    track.alt.xyaxes = (1.0, 0.0, 0.0, 0.0, 0.26, 0.97)
    track.fovy = 45.0
    wide = spec.worldbody.add_camera()
    wide.name = WIDE_CAMERA
    wide.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODYCOM
    wide.targetbody = root_body
    wide.pos = (0.0, -9.0, 2.5)
    wide.fovy = 45.0

    spec.visual.global_.offwidth, spec.visual.global_.offheight = OFFSCREEN_SIZE
    spec.visual.quality.shadowsize = 2048  # llvmpipe: 4096 cost ~20 % more per frame
    # Contact force arrows (mjVIS_CONTACTFORCE): length = force × map.force / meanmass; the
    # renderers set it from meanmass (rfc_gym.envs.rendering.CONTACT_FORCE_SCALE).
    spec.visual.map.force = 0.005
    spec.visual.scale.forcewidth = 0.03
    spec.visual.scale.contactwidth = 0.06
    spec.visual.scale.contactheight = 0.01
    spec.visual.rgba.contactforce = CONTACT_NORMAL_RGBA
    spec.visual.rgba.contactpoint = CONTACT_POINT_RGBA
    return spec
