"""Stable-Baselines3 ``VecEnv`` adapter of the RFC vector env (:mod:`rfc_gym.envs.vector`).

Made by :func:`make_sb3_vec_env`; kept here (not in :mod:`rfc_gym.envs.vector`) so that the env
layer never imports the SB3 layer, and importing the Gymnasium vector env does not import SB3 and
torch.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

from rfc_gym.envs.vector import RFCHumanoidVectorEnv

__all__ = ["RFCSB3VecEnv"]


class RFCSB3VecEnv(VecEnv):
    """An :class:`RFCHumanoidVectorEnv` (``SAME_STEP`` autoreset) behind SB3's ``VecEnv`` API.

    SB3 conventions: ``step_wait`` returns (obs (N, D) float32, rewards (N,) float32, dones (N,)
    bool, infos: list of N dicts); an ended episode is reset in the same step, its last
    observation in ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``
    True when it ended by truncation (the clip's last frame) rather than termination. Each info
    holds ``frame``, ``unstable``, ``deviated`` and the ``reward_<term>`` floats of the step (plus the detail
    arrays with ``vector_info_details=True``), and at an episode's end ``episode`` =
    {"r": return, "l": length, "t": seconds since this VecEnv was made}, as SB3's ``Monitor``
    writes it (so ``model.ep_info_buffer`` fills without a Monitor; a ``VecMonitor`` on top
    overwrites it with its own, equal, values).

    ``get_attr`` / ``env_method`` answer per sub-env: per-env state (``ref_index``, ``np_random``,
    ``sim``, ``model``, ``data``) or the value shared by all sub-envs (``reference``,
    ``residual_mode``, ``num_joint_actions``, ``residual_body_names``, ``dt``, spaces, …).
    ``set_attr`` accepts ``ref_index`` and the shared ``start_frame`` / ``init_noise``.
    ``env_method`` supports ``get_wrapper_attr`` and ``reset`` (of the given indices). No gym
    wrappers are applied, so ``env_is_wrapped`` is False for every class.
    """

    def __init__(self, venv: RFCHumanoidVectorEnv):
        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError("RFCSB3VecEnv needs an RFCHumanoidVectorEnv with autoreset_mode=AutoresetMode.SAME_STEP")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._ep_return = np.zeros(self.num_envs)
        self._ep_length = np.zeros(self.num_envs, dtype=np.int64)
        self._t_start = time.time()

    # Attributes the RFC tooling reads directly (e.g. VecResidualRegularizer's layout).
    @property
    def residual_mode(self) -> str:
        return self.venv.residual_mode

    @property
    def num_joint_actions(self) -> int:
        return self.venv.num_joint_actions

    @property
    def residual_body_names(self) -> list[str]:
        return self.venv.residual_body_names

    @property
    def reference(self):
        return self.venv.reference

    @property
    def dt(self) -> float:
        return self.venv.dt

    def reset(self) -> np.ndarray:
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        options = self._options[0] if self._options and self._options[0] else None
        obs, info = self.venv.reset(seed=seeds, options=options)
        self.reset_infos = [{"frame": int(info["frame"][i])} for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async(); call step(actions)")
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions.reshape(self.venv.action_space.shape))
        self._actions = None
        dones = terminated | truncated
        self._ep_return += rewards
        self._ep_length += 1
        final_info = info.get("final_info", {})
        keys = [k for k in info if not k.startswith("_") and k not in ("final_obs", "final_info")]
        # Each key's values and mask as Python lists, once per step (``tolist`` turns NumPy
        # scalars into Python ones in C; per-element indexing cost ~0.5 ms per 50-env step).
        columns = _columns(info, keys)
        final_columns = _columns(final_info, keys) if dones.any() else []
        infos: list[dict[str, Any]] = []
        for i, done in enumerate(dones.tolist()):
            d = {k: values[i] for k, values, mask in (final_columns if done else columns) if mask[i]}
            if done:
                d["terminal_observation"] = info["final_obs"][i]
                d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                d["episode"] = {
                    "r": round(float(self._ep_return[i]), 6),
                    "l": int(self._ep_length[i]),
                    "t": round(time.time() - self._t_start, 6),
                }
                self.reset_infos[i] = {"frame": int(info["frame"][i])}
                self._ep_return[i] = 0.0
                self._ep_length[i] = 0
            infos.append(d)
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [self.venv.env_attr(attr_name, i) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        idx = list(self._get_indices(indices))
        if attr_name == "ref_index":
            self.venv.ref_index[idx] = value
        elif len(idx) != self.num_envs:
            raise ValueError(f"{attr_name!r} is shared by all sub-envs; set it for all of them (indices=None)")
        else:
            self.venv.set_attr(attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        idx = list(self._get_indices(indices))
        if method_name == "get_wrapper_attr":
            return [self.venv.env_attr(method_args[0], i) for i in idx]
        if method_name == "reset":
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[idx] = True
            options = dict(method_kwargs.get("options") or {}, reset_mask=mask)
            obs, info = self.venv.reset(seed=method_kwargs.get("seed"), options=options)
            self._ep_return[idx] = 0.0
            self._ep_length[idx] = 0
            return [(obs[i], {"frame": int(info["frame"][i])}) for i in idx]
        raise AttributeError(
            "env_method supports 'get_wrapper_attr' and 'reset' on RFC vector envs, "
            f"not {method_name!r}"
        )

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        raise NotImplementedError("RFC humanoid envs do not render; record with rfc_gym.wrappers.RerunRecorder")


def _columns(info: dict[str, Any], keys: list[str]) -> list[tuple[str, list[Any], list[bool]]]:
    """``(key, values, mask)`` of the gymnasium vector ``info`` for each of ``keys`` it has, as
    per-env lists (NumPy scalars become Python scalars: SB3 infos are plain dicts, as from a
    single env)."""
    return [(k, _rows(info[k]), info[f"_{k}"].tolist()) for k in keys if k in info]


def _rows(values: np.ndarray) -> list[Any]:
    # 1-D: Python scalars (or the objects of an object array); N-D: one array row per env.
    return values.tolist() if values.ndim == 1 else list(values)


def make_sb3_vec_env(
    env_id: str, n_envs: int, seed: int | None = None, num_threads: int | None = None, **env_kwargs: Any
):
    """SB3 ``VecEnv`` of ``n_envs`` RFC humanoids of ``env_id`` (one of ``rfc_gym.ENV_IDS``, with or
    without a ``"rfc_gym:"`` prefix), stepped by one :class:`RFCHumanoidVectorEnv`
    (:class:`RFCSB3VecEnv`).

    :param seed: sub-env i is seeded with ``seed + i`` at the first ``reset()`` (as SB3's
        ``make_vec_env``); the action space is seeded with ``seed``.
    :param num_threads: physics threads (None: :func:`default_num_threads`).
    :param env_kwargs: the single env's kwargs (``clip=…``, …) and ``vector_info_details``.
    """
    import rfc_gym

    name = env_id.split(":", 1)[1] if ":" in env_id else env_id
    if name not in rfc_gym.ENV_IDS:
        raise ValueError(f"unknown RFC env id {env_id!r}; valid ids: {', '.join(rfc_gym.ENV_IDS)}")
    kwargs = {**gym.spec(name).kwargs, **env_kwargs}
    venv = RFCHumanoidVectorEnv(n_envs, num_threads=num_threads, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    sb3 = RFCSB3VecEnv(venv)
    if seed is not None:
        sb3.seed(int(seed))
        sb3.action_space.seed(int(seed))
    return sb3
