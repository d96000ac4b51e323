"""RFC's residual-force regularising reward, as a Gymnasium wrapper and as pure functions.

The RFC paper adds to the imitation reward r_im a term that keeps the residual forces small,

    r = r_im + w_reg · r_reg,

* RFC-Explicit: ``r_reg = exp(−(k_f Σ_j ‖ξ_j‖² + k_cp Σ_j ‖e_j‖²))`` with, for each residual
  body j, ξ_j = (f_j, τ_j) the 6-D residual wrench and e_j the contact point (body frame);
* RFC-Implicit: ``r_reg = exp(−k_r ‖η_r‖²)`` with η_r the 6-D residual wrench at the root.

ξ_j and η_r are in the paper's units, newtons (and N·m) / 100: the paper's policy outputs them
and the env multiplies by 100 (Supplement). Our env's wrench is ``action × residual_scale``
(default 100, the paper's; the wrench part of the action Box is ±10 so that it can hold the
body's weight, which the paper's unclipped output could), so the regulariser scores
``action × residual_scale / 100``: the same penalty for the same physical force whatever the
action scale (with the default scale, exactly the action). Contact points e_j are the normalised action components (``contact_scale`` 1 m). The env clips the
action to its ``action_space`` before applying it, so the regulariser is computed on the clipped
action: it penalises what was applied, and an out-of-range policy mean cannot earn an
arbitrarily small (or large) penalty for components that had no effect beyond the bound.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from rfc_gym.envs.residual import EXPLICIT_PER_BODY, IMPLICIT_SIZE, residual_action_size

__all__ = [
    "DEFAULT_W_REG",
    "DEFAULT_K_F",
    "DEFAULT_K_CP",
    "DEFAULT_K_R",
    "PAPER_WRENCH_UNIT",
    "IMPLICIT_RESIDUAL_SIZE",
    "EXPLICIT_RESIDUAL_SIZE_PER_BODY",
    "check_regularizer_setup",
    "explicit_regularizer",
    "implicit_regularizer",
    "residual_regularizer_from_action",
    "ResidualRegularizer",
    "INFO_KEY",
]

#: Weight of r_reg in the total reward.
DEFAULT_W_REG: float = 0.1
#: Explicit mode: weight of the squared residual wrench norms Σ_j ‖(f_j, τ_j)‖².
DEFAULT_K_F: float = 1.0
#: Explicit mode: weight of the squared contact-point norms Σ_j ‖e_j‖².
DEFAULT_K_CP: float = 4.0
#: Implicit mode: weight of the squared root wrench norm ‖η_r‖².
DEFAULT_K_R: float = 1.0
#: Newtons (N·m) per unit of the paper's residual output (its policy's wrench is scaled by 100).
PAPER_WRENCH_UNIT: float = 100.0

#: Implicit residual action: [force (3), torque (3)].
# The env's action layout (rfc_gym.envs.residual), re-exported under the names used here.
IMPLICIT_RESIDUAL_SIZE = IMPLICIT_SIZE
EXPLICIT_RESIDUAL_SIZE_PER_BODY = EXPLICIT_PER_BODY
_WRENCH_SIZE = 6
_POINT_SIZE = 3

#: Key of the unweighted r_reg in ``info`` (total reward = env reward + w_reg · this).
INFO_KEY = "reward_residual"


def explicit_regularizer(
    contact_points: np.ndarray, wrenches: np.ndarray, k_f: float = DEFAULT_K_F, k_cp: float = DEFAULT_K_CP
) -> np.ndarray:
    """RFC-Explicit regulariser ``exp(−(k_f Σ_j ‖ξ_j‖² + k_cp Σ_j ‖e_j‖²))``, in (0, 1].

    :param contact_points: e_j, shape ``(..., nb, 3)``, normalised action units (body frame).
    :param wrenches: ξ_j = (f_j, τ_j), shape ``(..., nb, 6)``, normalised action units.
    :param k_f: weight of the wrench term (≥ 0).
    :param k_cp: weight of the contact-point term (≥ 0).
    :return: shape ``(...)`` (a 0-d array for a single step).
    """
    e = np.asarray(contact_points, dtype=np.float64)
    xi = np.asarray(wrenches, dtype=np.float64)
    if e.shape[-1:] != (_POINT_SIZE,) or xi.shape[-1:] != (_WRENCH_SIZE,) or e.shape[:-1] != xi.shape[:-1]:
        raise ValueError(
            f"contact_points must be (..., nb, 3) and wrenches (..., nb, 6) with the same leading "
            f"shape; got {e.shape} and {xi.shape}."
        )
    energy = k_f * np.sum(xi * xi, axis=(-2, -1)) + k_cp * np.sum(e * e, axis=(-2, -1))
    return np.exp(-energy)


def implicit_regularizer(eta: np.ndarray, k_r: float = DEFAULT_K_R) -> np.ndarray:
    """RFC-Implicit regulariser ``exp(−k_r ‖η_r‖²)``, in (0, 1].

    :param eta: root residual wrench (force, torque), shape ``(..., 6)``, normalised action units.
    :param k_r: weight (≥ 0).
    :return: shape ``(...)``.
    """
    eta = np.asarray(eta, dtype=np.float64)
    if eta.shape[-1:] != (_WRENCH_SIZE,):
        raise ValueError(f"eta must have shape (..., 6) = (force, torque); got {eta.shape}.")
    return np.exp(-k_r * np.sum(eta * eta, axis=-1))


def residual_regularizer_from_action(
    action: np.ndarray,
    residual_mode: str,
    num_joint_actions: int,
    num_residual_bodies: int = 1,
    k_f: float = DEFAULT_K_F,
    k_cp: float = DEFAULT_K_CP,
    k_r: float = DEFAULT_K_R,
    wrench_unit: float = 1.0,
) -> np.ndarray:
    """r_reg from full (already clipped) actions ``(..., num_joint_actions + residual)``.

    Splits the residual part by the env layout (see the module docstring) and applies
    :func:`explicit_regularizer` or :func:`implicit_regularizer`. Batched over leading axes.

    :param wrench_unit: paper wrench units per action unit (``residual_scale / 100``); the
        wrench components are multiplied by it, contact points are not.
    """
    action = np.asarray(action, dtype=np.float64)
    residual = action[..., num_joint_actions:]
    if residual_mode == "implicit":
        if residual.shape[-1] != IMPLICIT_RESIDUAL_SIZE:
            raise ValueError(
                f"implicit residual must have {IMPLICIT_RESIDUAL_SIZE} components after the "
                f"{num_joint_actions} joint actions; the action has {residual.shape[-1]}."
            )
        return implicit_regularizer(residual * wrench_unit, k_r)
    if residual_mode == "explicit":
        expected = EXPLICIT_RESIDUAL_SIZE_PER_BODY * num_residual_bodies
        if residual.shape[-1] != expected:
            raise ValueError(
                f"explicit residual for {num_residual_bodies} bodies must have {expected} components "
                f"after the {num_joint_actions} joint actions; the action has {residual.shape[-1]}."
            )
        per_body = residual.reshape(residual.shape[:-1] + (num_residual_bodies, EXPLICIT_RESIDUAL_SIZE_PER_BODY))
        return explicit_regularizer(per_body[..., :_POINT_SIZE], per_body[..., _POINT_SIZE:] * wrench_unit, k_f, k_cp)
    raise ValueError(f"residual_mode must be 'implicit' or 'explicit' to regularise; got {residual_mode!r}.")


def check_regularizer_setup(
    weights: dict[str, float], mode: str, num_joint_actions: int, num_residual_bodies: int,
    action_space: Any, drop_hint: str,
) -> None:
    """Refuse what the regulariser cannot score: negative / non-finite weights, the NoResidual env
    (``drop_hint`` says how to remove the wrapper), an unknown mode, or an action space whose size
    is not ``num_joint_actions`` + the residual layout of ``mode``."""
    for name, value in weights.items():
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{name} must be a finite number ≥ 0, got {value}.")
    if mode == "none":
        raise ValueError(
            "the NoResidual env has no residual to regularise; use RFCHumanoid-Implicit-v0 or "
            f"RFCHumanoid-Explicit-v0, or {drop_hint}."
        )
    if mode not in ("implicit", "explicit"):
        raise ValueError(f"unknown residual_mode {mode!r}; expected 'none', 'implicit' or 'explicit'.")
    if not isinstance(action_space, gym.spaces.Box) or len(action_space.shape) != 1:
        raise ValueError(f"expected a 1-D Box action space, got {action_space!r}.")
    needed = num_joint_actions + residual_action_size(mode, num_residual_bodies)
    if needed != action_space.shape[0]:
        raise ValueError(
            f"action space has {action_space.shape[0]} components but a {mode} env with "
            f"{num_joint_actions} joint actions and {num_residual_bodies} residual bodies needs {needed}."
        )


class ResidualRegularizer(gym.Wrapper):
    """Adds ``w_reg · r_reg`` to the reward of an RFC env (Implicit or Explicit).

    ``info["reward_residual"]`` holds the **unweighted** r_reg in (0, 1], so
    ``reward = inner reward + w_reg * info["reward_residual"]``.

    The layout is read from ``env.unwrapped``: ``residual_mode`` ("implicit" / "explicit"),
    ``num_joint_actions`` and ``residual_body_names``. r_reg is computed on the action clipped to
    the action space (what the env applies), before the env's force scaling.

    :param env: an RFC env with a residual (not NoResidual), not already regularised (a second
        regulariser would add the penalty twice; that is refused).
    :param w_reg: weight of r_reg in the reward (≥ 0).
    :param k_f: Explicit: weight of Σ_j ‖(f_j, τ_j)‖².
    :param k_cp: Explicit: weight of Σ_j ‖e_j‖².
    :param k_r: Implicit: weight of ‖η_r‖².
    """

    def __init__(
        self,
        env: gym.Env,
        w_reg: float = DEFAULT_W_REG,
        k_f: float = DEFAULT_K_F,
        k_cp: float = DEFAULT_K_CP,
        k_r: float = DEFAULT_K_R,
    ) -> None:
        inner = env
        while isinstance(inner, gym.Wrapper):
            if isinstance(inner, ResidualRegularizer):
                raise ValueError(
                    f"{env} already has a ResidualRegularizer; a second one would add w_reg · r_reg twice. "
                    "Apply it once (rfc-gym train and the RL Zoo YAML already add it)."
                )
            inner = inner.env
        super().__init__(env)
        base = env.unwrapped
        missing = [a for a in ("residual_mode", "num_joint_actions", "residual_body_names") if not hasattr(base, a)]
        if missing:
            raise ValueError(
                f"ResidualRegularizer needs an RFC env exposing {missing} on env.unwrapped; got "
                f"{type(base).__name__}. Wrap an RFCHumanoid-Implicit/Explicit env."
            )
        self.residual_mode: str = base.residual_mode
        self.num_joint_actions: int = int(base.num_joint_actions)
        self.num_residual_bodies: int = len(base.residual_body_names)
        check_regularizer_setup(
            {"w_reg": w_reg, "k_f": k_f, "k_cp": k_cp, "k_r": k_r}, self.residual_mode, self.num_joint_actions,
            self.num_residual_bodies, env.action_space, "drop the ResidualRegularizer wrapper",
        )
        self.w_reg, self.k_f, self.k_cp, self.k_r = float(w_reg), float(k_f), float(k_cp), float(k_r)
        self.wrench_unit = float(getattr(base, "residual_scale", PAPER_WRENCH_UNIT)) / PAPER_WRENCH_UNIT

    def regularizer(self, action: np.ndarray) -> float:
        """Unweighted r_reg of one action (clipped to the action space first)."""
        space = self.env.action_space
        clipped = np.clip(np.asarray(action, dtype=np.float64), space.low, space.high)
        return float(
            residual_regularizer_from_action(
                clipped, self.residual_mode, self.num_joint_actions, self.num_residual_bodies,
                self.k_f, self.k_cp, self.k_r, self.wrench_unit,
            )
        )

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        r_reg = self.regularizer(action)
        info = dict(info)
        info[INFO_KEY] = r_reg
        return obs, float(reward) + self.w_reg * r_reg, terminated, truncated, info
