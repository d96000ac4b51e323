"""Evaluate a trained RFC policy: deterministic rollouts and motion-imitation metrics.

For each start mode (reference frame 0, and random reference frames) ``episodes`` episodes are
rolled out with the policy's mean action; every recorded state (the reset state included) is
compared with the reference frame it is aligned with (``env.unwrapped.ref_index``) by
:func:`rfc_gym.metrics.episode_metrics`, then averaged by :func:`rfc_gym.metrics.aggregate`.

Accepted inputs: whatever :func:`rfc_gym.sb3.loading.load_policy` accepts (an ``rfc-gym train``
run folder or a file in it, a shipped model ``models/NAME``, an RL Zoo run folder or a file in it,
a model ``.zip`` with its statistics); a model is always paired with the observation statistics
of the same moment of training, or refused.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from rfc_gym.metrics import aggregate, episode_metrics
from rfc_gym.sb3.loading import LoadedPolicy, PairingError, load_policy

__all__ = [
    "START_MODES",
    "LoadedPolicy",
    "PairingError",
    "EpisodeRecord",
    "load_policy",
    "rollout_episode",
    "evaluate",
    "evaluate_policy_on",
]

#: Start modes: reference frame 0, and a random reference frame per episode.
START_MODES: dict[str, int | str] = {"frame0": 0, "random": "random"}
#: Extra steps allowed beyond the clip length before an episode is cut (a safety cap: the env
#: truncates at the clip's last frame by itself).
_STEP_CAP_MARGIN = 10
#: Seeds are NumPy's: integers in [0, 2**32 - 1] (the largest episode's seed included).
MAX_SEED = 2**32 - 1
#: Env kwargs an evaluation chooses itself (the clip from ``clip=``, each episode's start frame,
#: no rendering); an override of one would be ignored or, for the clip, recorded but not used.
_POLICY_KWARGS = ("clip", "start_frame", "render_mode")


@dataclass
class EpisodeRecord:
    """One rollout, frame-aligned with the reference.

    Arrays over the T recorded states (the reset state, then one per step):
    ``sim_pos``/``ref_pos`` (T, nb, 3) world m, ``sim_quat``/``ref_quat`` (T, nb, 4) wxyz,
    ``ref_index`` (T,) reference frames; per step (T−1): ``residual_force`` (T−1, nr, 3) world N,
    ``residual_torque`` (T−1, nr, 3) world N·m, ``rewards`` (T−1,).
    """

    sim_pos: np.ndarray
    ref_pos: np.ndarray
    sim_quat: np.ndarray
    ref_quat: np.ndarray
    ref_index: np.ndarray
    residual_force: np.ndarray
    residual_torque: np.ndarray
    rewards: np.ndarray
    terminated: bool
    truncated: bool
    start_frame: int
    clip_frames: int
    #: Synthesis episodes (KinematicPolicyTargets) track generated motion up to a horizon, not a clip.
    open_ended: bool = False

    @property
    def completed(self) -> bool:
        """Reached the clip's last frame (synthesis: the horizon) without early termination."""
        if self.open_ended:
            return self.truncated and not self.terminated
        return self.truncated and not self.terminated and int(self.ref_index[-1]) == self.clip_frames - 1


def _record(base: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    i = int(base.ref_index)
    ref = base.reference
    # xpos[0] is MuJoCo's world body; the reference arrays already exclude it.
    return base.data.xpos[1:].copy(), ref.body_pos[i].copy(), base.data.xquat[1:].copy(), ref.body_quat[i].copy(), i


def rollout_episode(
    env: gym.Env,
    act: Callable[[np.ndarray], np.ndarray],
    start_frame: int | str = 0,
    seed: int | None = None,
    max_steps: int | None = None,
) -> EpisodeRecord:
    """Roll one episode out with ``act`` (obs → action) from ``start_frame`` (int or "random")."""
    base = env.unwrapped
    obs, _ = env.reset(seed=seed, options={"start_frame": start_frame})
    try:  # a synthesis env runs to its horizon, whatever the reference window in use
        horizon: int | None = int(env.get_wrapper_attr("horizon"))
    except AttributeError:
        horizon = None
    clip_frames = int(base.reference.num_frames) if horizon is None else int(base.ref_index) + horizon + 1
    cap = max_steps if max_steps is not None else clip_frames + _STEP_CAP_MARGIN
    sim_pos, ref_pos, sim_quat, ref_quat, idx = ([] for _ in range(5))
    forces, torques, rewards = [], [], []
    start = int(base.ref_index)
    terminated = truncated = False

    def keep() -> None:
        for out, value in zip((sim_pos, ref_pos, sim_quat, ref_quat, idx), _record(base)):
            out.append(value)

    keep()
    for _ in range(cap):
        obs, reward, terminated, truncated, info = env.step(act(obs))
        keep()
        forces.append(np.reshape(info.get("residual_force", np.zeros((0, 3))), (-1, 3)))
        torques.append(np.reshape(info.get("residual_torque", np.zeros((0, 3))), (-1, 3)))
        rewards.append(float(reward))
        if terminated or truncated:
            break
    nr = forces[0].shape[0] if forces else 0
    return EpisodeRecord(
        sim_pos=np.asarray(sim_pos), ref_pos=np.asarray(ref_pos),
        sim_quat=np.asarray(sim_quat), ref_quat=np.asarray(ref_quat),
        ref_index=np.asarray(idx, dtype=np.int64),
        residual_force=np.asarray(forces).reshape(len(forces), nr, 3),
        residual_torque=np.asarray(torques).reshape(len(torques), nr, 3),
        rewards=np.asarray(rewards), terminated=bool(terminated), truncated=bool(truncated),
        start_frame=start, clip_frames=clip_frames, open_ended=horizon is not None,
    )


def record_metrics(record: EpisodeRecord) -> dict[str, Any]:
    """:func:`rfc_gym.metrics.episode_metrics` of one rollout (+ ``start_frame``, ``return``).

    ``clip_length`` is the number of reference frames from the start frame to the clip's end.
    NoResidual episodes report residual means of 0 (no residual force is applied).
    """
    def residual(values: np.ndarray) -> np.ndarray:
        return values if values.shape[1] > 0 else np.zeros((max(len(values), 1), 1, 3))

    m: dict[str, Any] = episode_metrics(
        record.sim_pos, record.ref_pos, record.sim_quat, record.ref_quat,
        completed=record.completed, clip_length=record.clip_frames - record.start_frame,
        residual_force=residual(record.residual_force), residual_torque=residual(record.residual_torque),
    )
    m["start_frame"] = record.start_frame
    m["end_frame"] = int(record.ref_index[-1])
    m["return"] = float(record.rewards.sum())
    return m


def evaluate_policy_on(
    policy: LoadedPolicy,
    clip: str,
    episodes: int = 5,
    seed: int = 0,
    start_modes: Sequence[str] = tuple(START_MODES),
    env_kwargs: dict[str, Any] | None = None,
    start_frames: Sequence[int] = (),
) -> dict[str, Any]:
    """Run ``episodes`` episodes per start mode; returns per-episode metrics and their aggregate.

    :param start_frames: also one deterministic episode from each of these reference frames
        (``results["frames"]``; each episode's ``end_frame`` says where it fell or ended), to find
        where along the clip a policy fails.
    """
    import rfc_gym.envs  # noqa: F401, PLC0415 - registers the env ids

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}.")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= MAX_SEED - episodes:
        raise ValueError(
            f"seed must be an integer in [0, {MAX_SEED - episodes}] (episode k uses seed + k, and NumPy seeds are "
            f"in [0, 2**32 - 1]), got {seed!r}; pass --seed 0 or another non-negative number."
        )
    fixed = sorted(set(env_kwargs or {}) & set(_POLICY_KWARGS))
    if fixed:
        raise ValueError(
            f"env_kwargs {', '.join(f'{k}={(env_kwargs or {})[k]!r}' for k in fixed)}: the evaluation sets "
            f"{', '.join(fixed)} itself; give the clip with --clip NAME (python: clip=NAME), not as an env kwarg."
        )
    unknown = [m for m in start_modes if m not in START_MODES]
    if unknown:
        raise ValueError(f"unknown start mode(s) {unknown}; valid: {', '.join(START_MODES)}.")
    kwargs = {**policy.env_kwargs, **(env_kwargs or {}), "clip": clip}
    env = gym.make(policy.env_id, **kwargs)
    try:
        for what in ("observation", "action"):
            want, got = getattr(policy.model, f"{what}_space").shape, getattr(env, f"{what}_space").shape
            if want != got:
                raise ValueError(
                    f"{policy.source} expects {what}s of shape {want}, but {policy.env_id} on clip {clip!r} has "
                    f"{got}; evaluate with the env settings it was trained with."
                )
        results: dict[str, Any] = {}
        for mode in start_modes:
            per_episode = []
            for k in range(episodes):
                record = rollout_episode(env, policy.act, START_MODES[mode], seed=seed + k)
                per_episode.append(record_metrics(record))
            results[mode] = {"aggregate": aggregate(per_episode), "episodes": per_episode}
        if start_frames:
            per_episode = [record_metrics(rollout_episode(env, policy.act, int(f), seed=seed)) for f in start_frames]
            results["frames"] = {"aggregate": aggregate(per_episode), "episodes": per_episode}
    finally:
        env.close()
    return {"model": policy.source, "env_id": policy.env_id, "clip": clip, "episodes_per_mode": episodes, "results": results}


def evaluate(
    path: str | os.PathLike,
    clip: str | None = None,
    episodes: int = 5,
    seed: int = 0,
    env_id: str | None = None,
    vec_normalize: str | os.PathLike | None = None,
    start_modes: Sequence[str] = tuple(START_MODES),
    normalize: bool = True,
    start_frames: Sequence[int] = (),
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Load ``path`` (run folder or model) and evaluate it on ``clip`` (default: its training clip).

    :param normalize: False: raw observations (a policy trained without VecNormalize).
    :param start_frames: see :func:`evaluate_policy_on`.
    :param env_kwargs: env constructor arguments over the policy's own (e.g. ``anchor_root=False``).
    """
    policy = load_policy(path, env_id=env_id, vec_normalize=vec_normalize, normalize=normalize)
    clip = clip or policy.clip
    if clip is None:
        raise ValueError(f"{path} does not record its training clip; pass --clip NAME.")
    report = evaluate_policy_on(policy, clip, episodes=episodes, seed=seed, start_modes=start_modes,
                                start_frames=start_frames, env_kwargs=env_kwargs)
    if env_kwargs:
        report["env_kwargs_override"] = dict(env_kwargs)
    report["model_file"] = None if policy.model_path is None else str(policy.model_path)
    report["statistics"] = None if policy.stats_path is None else str(policy.stats_path)
    return report


def finite_or_none(value: Any) -> Any:
    """NaN / inf → None (JSON has no NaN)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_or_none(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return finite_or_none(value.item())
    return value
