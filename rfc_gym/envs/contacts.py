"""Contact points and forces in the world frame, for ``info`` and the loggers.

``mj_contactForce`` gives each contact's force in its contact frame, whose axes are the **rows**
of ``contact.frame`` (row 0 = normal, from geom1 to geom2; rows 1, 2 = tangents); the world force
is ``frame.T @ f``, the force geom1 exerts on geom2 (a body on the ground plane, geom1, gets an
upward normal force). With the pyramidal cone and condim 3 everywhere (this humanoid's setting)
all contacts are decoded at once from ``efc_force``; otherwise one ``mj_contactForce`` per contact.
"""

from __future__ import annotations

import mujoco
import numpy as np

# Pyramidal friction cone with condim 3: 2·(3 − 1) = 4 constraint rows per contact.
_PYRAMID_ROWS = np.arange(4)
_NUM_PYRAMID_ROWS = len(_PYRAMID_ROWS)
_EMPTY = np.empty((0, 3))


def all_pyramidal_condim3(model: mujoco.MjModel) -> bool:
    """Whether every contact of ``model`` is a condim-3 contact under the pyramidal cone (then
    :func:`contact_forces_world` decodes them all at once)."""
    return bool(model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and (model.geom_condim == 3).all() and model.npair == 0)


def contact_forces_world(
    model: mujoco.MjModel, data: mujoco.MjData, pyramid3: bool | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (ncon, 3, world m) and total and normal forces (ncon, 3, world N) of the active
    contacts; friction = total − normal.

    :param pyramid3: :func:`all_pyramidal_condim3` of ``model`` if already known (hot path).
    """
    n = data.ncon
    if n == 0:
        return _EMPTY.copy(), _EMPTY.copy(), _EMPTY.copy()
    if pyramid3 is None:
        pyramid3 = all_pyramidal_condim3(model)
    con = data.contact
    adr = con.efc_address
    frame = con.frame.reshape(n, 3, 3)  # rows: normal, tangent 1, tangent 2 (world)
    local = np.empty((n, 3))  # normal, tangent-1, tangent-2 force in the contact frame
    p = None
    if pyramid3:
        a0, a1 = int(adr[0]), int(adr[-1])
        if a0 >= 0 and a1 == a0 + _NUM_PYRAMID_ROWS * (n - 1):
            # Active contacts get consecutive 4-row blocks in contact order (inactive ones
            # none): first and last this far apart means all n are active and contiguous.
            p = data.efc_force[a0 : a0 + _NUM_PYRAMID_ROWS * n].reshape(n, _NUM_PYRAMID_ROWS)
        elif adr.min() >= 0:
            p = data.efc_force[adr[:, None] + _PYRAMID_ROWS]
    if p is not None:
        # mj_contactForce (mju_decodePyramid) for all contacts at once: normal = Σ of the 4
        # pyramid-edge forces (in order), friction_k = (p_2k − p_2k+1) · μ_k.
        np.add.reduce(p, axis=1, out=local[:, 0])
        np.multiply(p[:, 0::2] - p[:, 1::2], con.friction[:, 0:2], out=local[:, 1:])
    else:
        buf = np.zeros(6)
        for i in range(n):
            mujoco.mj_contactForce(model, data, i, buf)
            local[i] = buf[:3]
    total = np.matmul(local[:, None, :], frame)[:, 0]  # Σ_k f_k · frame row k
    normal = frame[:, 0] * local[:, 0:1]
    return con.pos.copy(), total, normal
