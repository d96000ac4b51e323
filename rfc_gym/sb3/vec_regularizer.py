"""RFC's residual-force regulariser as an SB3 ``VecEnvWrapper`` (batched over the sub-envs).

Same reward as :class:`rfc_gym.wrappers.residual_regularizer.ResidualRegularizer` (one wrapper per
Gymnasium env), for vector envs that are not a list of Gymnasium envs (the fast RFC vector env):
``reward_i += w_reg · r_reg(a_i)`` with r_reg computed by the same pure function on the action
clipped to the action space, and ``infos[i]["reward_residual"]`` = the unweighted r_reg.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from rfc_gym.wrappers.residual_regularizer import (
    DEFAULT_K_CP,
    DEFAULT_K_F,
    DEFAULT_K_R,
    DEFAULT_W_REG,
    INFO_KEY,
    PAPER_WRENCH_UNIT,
    ResidualRegularizer,
    check_regularizer_setup,
    residual_regularizer_from_action,
)

__all__ = ["VecResidualRegularizer", "find_vec_regularizer", "require_residual", "residual_body_names", "residual_layout", "residual_scale_of"]

_LAYOUT_ATTRS = ("residual_mode", "num_joint_actions", "residual_body_names")


def _layout_attr(venv: VecEnv, name: str) -> Any:
    """Attribute ``name`` of the vector env itself (or what it wraps), else of sub-env 0 through
    ``get_attr`` (works for ``DummyVecEnv`` / ``SubprocVecEnv`` over RFC envs)."""
    obj: Any = venv
    while obj is not None:
        if name in getattr(obj, "__dict__", {}) or hasattr(type(obj), name):
            return getattr(obj, name)
        obj = getattr(obj, "venv", None)
    try:
        return venv.get_attr(name, indices=[0])[0]
    except (AttributeError, NotImplementedError) as exc:
        raise ValueError(
            f"VecResidualRegularizer needs an RFC vector env exposing {name!r} (on the vector "
            f"env or through get_attr); {type(venv).__name__} has none ({exc}). Wrap a vector "
            "env of RFCHumanoid-Implicit/Explicit envs, or give the layout explicitly."
        ) from exc


def residual_layout(venv: VecEnv) -> tuple[str, int, int]:
    """``(residual_mode, num_joint_actions, num_residual_bodies)`` of an RFC vector env."""
    values = {name: _layout_attr(venv, name) for name in _LAYOUT_ATTRS}
    return str(values["residual_mode"]), int(values["num_joint_actions"]), len(values["residual_body_names"])


def residual_body_names(venv: VecEnv) -> list[str]:
    """The bodies an RFC vector env applies residual wrenches to, in action order (RFC-Explicit:
    its ``residual_bodies``; RFC-Implicit: the root)."""
    return [str(n) for n in _layout_attr(venv, "residual_body_names")]


def require_residual(venv: VecEnv, owner: str) -> tuple[str, int, int]:
    """:func:`residual_layout` of an env with a residual force; a ValueError naming ``owner`` (a
    recipe callback) for the NoResidual env."""
    layout = residual_layout(venv)
    if layout[0] == "none":
        raise ValueError(
            f"{owner} needs an env with a residual force (RFC-Implicit or RFC-Explicit); "
            "this one has none. Remove the callback from the YAML entry."
        )
    return layout


def residual_scale_of(venv: VecEnv) -> float | None:
    """The sub-envs' ``residual_scale`` now (N or N·m per action unit): on the vector env or what
    it wraps, else sub-env 0's through ``get_attr``; None if no env says."""
    obj: Any = venv
    while obj is not None:
        if "residual_scale" in getattr(obj, "__dict__", {}) or hasattr(type(obj), "residual_scale"):
            return float(obj.residual_scale)
        obj = getattr(obj, "venv", None)
    try:
        return float(venv.get_attr("residual_scale", indices=[0])[0])
    except (AttributeError, NotImplementedError, TypeError, ValueError):
        return None


def find_vec_regularizer(venv: VecEnv) -> "VecResidualRegularizer | None":
    """The :class:`VecResidualRegularizer` among ``venv`` and the vector envs it wraps, or None
    (e.g. RL Zoo's per-env :class:`~rfc_gym.wrappers.residual_regularizer.ResidualRegularizer`)."""
    env: Any = venv
    while env is not None and not isinstance(env, VecResidualRegularizer):
        env = getattr(env, "venv", None)
    return env


class VecResidualRegularizer(VecEnvWrapper):
    """Adds ``w_reg · r_reg`` to every sub-env's reward (RFC-Implicit or RFC-Explicit).

    :param venv: a vector env of RFC envs with a residual (not NoResidual).
    :param w_reg, k_f, k_cp, k_r: as :class:`~rfc_gym.wrappers.residual_regularizer.ResidualRegularizer`.
    :param layout: ``(residual_mode, num_joint_actions, num_residual_bodies)``; None: read with
        :func:`residual_layout`.
    """

    def __init__(
        self,
        venv: VecEnv,
        w_reg: float = DEFAULT_W_REG,
        k_f: float = DEFAULT_K_F,
        k_cp: float = DEFAULT_K_CP,
        k_r: float = DEFAULT_K_R,
        layout: tuple[str, int, int] | None = None,
        residual_scale: float | None = None,
    ) -> None:
        inner: VecEnv | None = venv
        while inner is not None:
            if isinstance(inner, VecResidualRegularizer):
                raise ValueError("this vector env already has a VecResidualRegularizer; a second one would add w_reg · r_reg twice.")
            inner = getattr(inner, "venv", None)
        try:
            wrapped = any(venv.env_is_wrapped(ResidualRegularizer))
        except (NotImplementedError, AttributeError):
            wrapped = False
        if wrapped:
            raise ValueError(
                "the sub-envs already have a ResidualRegularizer; a VecResidualRegularizer on top would add "
                "w_reg · r_reg twice. Keep one of them."
            )
        super().__init__(venv)
        mode, num_joint, num_bodies = layout if layout is not None else residual_layout(venv)
        check_regularizer_setup(
            {"w_reg": w_reg, "k_f": k_f, "k_cp": k_cp, "k_r": k_r}, mode, num_joint, num_bodies,
            venv.action_space, "drop the regulariser (env_wrapper: null in the YAML)",
        )
        self.residual_mode, self.num_joint_actions, self.num_residual_bodies = mode, num_joint, num_bodies
        self.w_reg, self.k_f, self.k_cp, self.k_r = float(w_reg), float(k_f), float(k_cp), float(k_r)
        if residual_scale is None:
            residual_scale = residual_scale_of(venv)
        if residual_scale is None:
            residual_scale = PAPER_WRENCH_UNIT
        self.wrench_unit = float(residual_scale) / PAPER_WRENCH_UNIT
        self._actions: np.ndarray | None = None

    def regularizer(self, actions: np.ndarray) -> np.ndarray:
        """Unweighted r_reg of a batch of actions ``(num_envs, action_dim)`` → ``(num_envs,)``."""
        space = self.action_space
        assert isinstance(space, spaces.Box)
        clipped = np.clip(np.asarray(actions, dtype=np.float64), space.low, space.high)
        return residual_regularizer_from_action(
            clipped, self.residual_mode, self.num_joint_actions, self.num_residual_bodies,
            self.k_f, self.k_cp, self.k_r, self.wrench_unit,
        )

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.array(actions, copy=True)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async(); call step(actions).")
        r_reg = self.regularizer(self._actions.reshape(self.num_envs, -1))
        self._actions = None
        for info, value in zip(infos, r_reg):
            info[INFO_KEY] = float(value)
        rewards = np.asarray(rewards, dtype=np.float32) + np.float32(self.w_reg) * r_reg.astype(np.float32)
        return obs, rewards, dones, infos

    def reset(self) -> Any:
        return self.venv.reset()
