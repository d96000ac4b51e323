"""The training env of a run: which env id and kwargs, the base vector env, and its wrappers.

Env stack (innermost first)::

    make_train_env(...)       fast RFC vector env (or DummyVecEnv / SubprocVecEnv of gym.make)
    VecResidualRegularizer    + w_reg · r_reg (the YAML's env_wrapper ResidualRegularizer)
    VecMonitor                episode return (regulariser included) / length for SB3's logs
    VecNormalize              running observation normalisation only (norm_reward=False)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor, VecNormalize

import rfc_gym
from rfc_gym.envs.residual import RESIDUAL_SCALE
from rfc_gym.sb3.callbacks import ResidualActionLayout
from rfc_gym.sb3.loading import load_vec_normalize
from rfc_gym.sb3.recipe import ZooHyperparams, base_env_id, synthesis_env_id
from rfc_gym.sb3.vec_regularizer import VecResidualRegularizer, residual_layout

__all__ = [
    "CVAE_KWARG",
    "ENV_IDS",
    "REGULARIZER_WRAPPER",
    "SYNTHESIS_ENV_IDS",
    "TRAIN_ENV_IDS",
    "VEC_ENV_KINDS",
    "make_train_env",
    "residual_action_layout",
    "resolve_env",
    "wrap_train_env",
]

#: The RFC (mocap-tracking) env ids.
ENV_IDS: tuple[str, ...] = tuple(rfc_gym.ENV_IDS)
#: The extended-motion-synthesis ids (a CVAE proposes the reference; ``--cvae DIR``).
SYNTHESIS_ENV_IDS: tuple[str, ...] = tuple(rfc_gym.SYNTHESIS_ENV_IDS)
#: Every env id a run can train.
TRAIN_ENV_IDS: tuple[str, ...] = ENV_IDS + SYNTHESIS_ENV_IDS
#: Env kwarg of the synthesis ids naming the CVAE (directory or cvae.pt).
CVAE_KWARG = "cvae_model"
#: Base vector env choices for :func:`make_train_env`.
VEC_ENV_KINDS: tuple[str, ...] = ("auto", "fast", "dummy", "subproc")
#: Class path of the Gymnasium regulariser in the YAML; rfc-gym train applies its VecEnv twin.
REGULARIZER_WRAPPER = "rfc_gym.wrappers.residual_regularizer.ResidualRegularizer"


def make_train_env(
    env_id: str, n_envs: int, seed: int, env_kwargs: dict[str, Any] | None = None, kind: str = "auto"
) -> VecEnv:
    """The base (unwrapped) vector env of the rollout: THE place that picks the implementation.

    :param kind: ``"fast"`` the RFC vector env (``rfc_gym.sb3.vec_env.make_sb3_vec_env``),
        ``"dummy"`` / ``"subproc"`` SB3's DummyVecEnv / SubprocVecEnv over ``gym.make(env_id)``,
        ``"auto"`` fast when available and the id is an RFC (mocap) id, else dummy. The
        synthesis ids wrap a Gymnasium env (the CVAE proposes each env's reference), which the
        fast env does not batch: they run in a DummyVecEnv (or SubprocVecEnv).
    :param seed: sub-env i is seeded with ``seed + i``.
    """
    if kind not in VEC_ENV_KINDS:
        raise ValueError(f"unknown vector env kind {kind!r}; choose one of {', '.join(VEC_ENV_KINDS)}.")
    env_kwargs = dict(env_kwargs or {})
    if env_id not in ENV_IDS and kind == "fast":
        raise ValueError(
            f"the fast RFC vector env steps the RFC ids ({', '.join(ENV_IDS)}), not {env_id!r}; "
            "use --vec-env auto, dummy or subproc."
        )
    if kind in ("auto", "fast") and env_id in ENV_IDS:
        from rfc_gym.sb3.vec_env import make_sb3_vec_env  # noqa: PLC0415 - MuJoCo threads only when used

        return make_sb3_vec_env(env_id, n_envs, seed, **env_kwargs)

    def make(rank: int):
        def _thunk() -> gym.Env:
            # SubprocVecEnv workers unpickle this closure by value, so they must register the ids.
            import rfc_gym  # noqa: F401, PLC0415

            return gym.make(env_id, **env_kwargs)

        return _thunk

    factories = [make(i) for i in range(n_envs)]
    venv: VecEnv = SubprocVecEnv(factories, start_method="spawn") if kind == "subproc" else DummyVecEnv(factories)
    venv.seed(seed)
    return venv


def residual_action_layout(venv: VecEnv, env_kwargs: dict[str, Any] | None = None) -> ResidualActionLayout | None:
    """The residual layout and wrench scale of an RFC vector env (None if it cannot tell).

    The scale is read from sub-env 0's simulation where it lives in this process; a
    SubprocVecEnv cannot send its simulation across (MuJoCo objects do not pickle), so there it
    is ``env_kwargs["residual_scale"]``, else the env's default.
    """
    try:
        mode, num_joint, num_bodies = residual_layout(venv)
        if isinstance(venv, SubprocVecEnv):
            scale = float((env_kwargs or {}).get("residual_scale", RESIDUAL_SCALE))
        else:
            scale = float(venv.get_attr("sim", indices=[0])[0].options.residual_scale)
    except (ValueError, AttributeError, NotImplementedError, KeyError):
        return None
    return ResidualActionLayout(mode, num_joint, num_bodies, scale)


def wrap_train_env(venv: VecEnv, hp: ZooHyperparams, vec_normalize_path: str | os.PathLike | None = None) -> VecEnv:
    """Regulariser (if the YAML asks for it), VecMonitor, then VecNormalize (new or loaded)."""
    for name, kwargs in hp.wrappers:
        if name != REGULARIZER_WRAPPER:
            raise ValueError(
                f"env_wrapper {name!r} has no vector-env version in rfc-gym train (only {REGULARIZER_WRAPPER}); "
                "remove it from the YAML or train with RL Zoo (python -m rl_zoo3.train)."
            )
        venv = VecResidualRegularizer(venv, **kwargs)
    venv = VecMonitor(venv)
    if hp.normalize_kwargs is None:
        return venv
    if vec_normalize_path is not None:
        stats = load_vec_normalize(vec_normalize_path)  # checked, frozen
        stats.set_venv(venv)
        stats.training = True  # keep updating the running statistics where they left off
        stats.norm_reward = bool(hp.normalize_kwargs.get("norm_reward", True))
        return stats
    return VecNormalize(venv, **hp.normalize_kwargs)


def resolve_env(env_id: str, cvae: str | os.PathLike | None, env_kwargs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The env id and kwargs a run trains on: with a CVAE (``cvae``, or a ``cvae_model`` path in
    ``env_kwargs``), ``env_id``'s synthesis id and ``cvae_model`` = the CVAE's absolute path (so a
    resumed run finds it from any directory)."""
    if env_id not in TRAIN_ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; valid: {', '.join(TRAIN_ENV_IDS)}.")
    kwargs = dict(env_kwargs)
    given = kwargs.pop(CVAE_KWARG, None)
    if given is not None and not isinstance(given, (str, os.PathLike)):
        # A CVAE object (Python API): nothing to resolve; it selects the synthesis id all the same.
        if cvae is not None:
            raise ValueError(f"give the CVAE once: cvae={cvae} or env kwarg {CVAE_KWARG}, not both.")
        return synthesis_env_id(env_id), {**kwargs, CVAE_KWARG: given}
    if cvae is not None and given is not None and Path(given).resolve() != Path(cvae).resolve():
        raise ValueError(f"two CVAEs: --cvae {cvae} and the env kwarg {CVAE_KWARG}={given}; give one.")
    cvae = cvae if cvae is not None else given
    if cvae is None:
        if env_id in SYNTHESIS_ENV_IDS:
            raise ValueError(
                f"{env_id} tracks the motion a CVAE proposes; pass --cvae DIR (an `rfc-gym cvae train` "
                f"output), e.g. rfc-gym train --env {base_env_id(env_id)} --cvae runs/cvae."
            )
        return env_id, kwargs
    return synthesis_env_id(env_id), {**kwargs, CVAE_KWARG: str(Path(cvae).resolve())}
