"""The RFC humanoid as a native Gymnasium vector env, and its Stable-Baselines3 ``VecEnv`` adapter.

:class:`RFCHumanoidVectorEnv` steps N humanoids (N :class:`~rfc_gym.envs.simulation.HumanoidSim`
cores, each with its own ``MjModel`` copy and ``MjData``) per call:

* **physics in C, in parallel**: a persistent thread pool of ``num_threads`` (the calling thread
  is one of them) steps contiguous chunks of the cores; MuJoCo's bindings release the GIL inside
  ``mj_step``, so the chunks run concurrently. Each core's per-env Python work (action → controls,
  the post-step kinematics, its observation, copying its reward inputs out) runs in the same
  worker, overlapping the other workers' physics;
* **rewards as array operations over all N**: the reward inputs are gathered into (N, …) arrays
  and one :class:`~rfc_gym.envs.rewards.ImitationReward` call compares them with the reference
  (whose tables are built once per clip); observations are the single env's
  :func:`~rfc_gym.envs.observations.write_observation` per env (float arithmetic on the root's
  few numbers, cheaper per env than NumPy calls on (N, …) arrays are per batch for small N);
* **episode logic exactly as the single env** (:class:`~rfc_gym.envs.humanoid_env.RFCHumanoidEnv`,
  same kwargs, same reset via :func:`~rfc_gym.envs.humanoid_env.initial_state`): for the same
  seeds and actions the transitions equal those of N single envs ``gym.make(id, ...)`` reset with
  seeds ``seed + i`` (tests/envs/test_vector.py checks it, through autoresets).

Autoreset follows Gymnasium 1.x (``autoreset_mode``): ``NEXT_STEP`` (default): the step after an
episode ends ignores that env's action and returns its reset observation with reward 0 and
``terminated = truncated = False``; ``SAME_STEP``: the reset happens in the step that ends the
episode, the episode's last observation and info going to ``info["final_obs"]`` (object array)
and ``info["final_info"]``; ``DISABLED``: reset ended envs with
``reset(options={"reset_mask": mask})``.

Infos are Gymnasium's dict of arrays with ``_key`` masks (as ``VectorEnv._add_info`` builds
them): ``frame`` (N,) int (reference frame of the returned state), ``unstable`` (N,) bool and
``reward_<term>`` (N,) float, the masks False for envs that did not step (autoreset), and, in a
step where a core raised a MuJoCo warning for the first time in its episode,
``mujoco_warnings`` (object array of text tuples, masked as the others). The per-env
residual and contact arrays of the single env's info are left out unless
``vector_info_details=True``, because contacts are ragged (ncon differs per env) and copying them
costs time: then ``residual_force`` / ``residual_torque`` / ``residual_point`` are (N, nb, 3),
``joint_torque`` (N, J), and ``contact_pos`` / ``contact_force`` / ``contact_normal_force``
object arrays (N,) of (ncon_i, 3) arrays.

:func:`make_sb3_vec_env` wraps it (``SAME_STEP``) as an SB3 ``VecEnv``
(:class:`rfc_gym.sb3.vec_env.RFCSB3VecEnv`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from rfc_gym.envs.humanoid_env import RFCHumanoidEnv, body_deviation, check_number, check_start_frame, initial_state
from rfc_gym.envs.observations import write_observation
from rfc_gym.envs.simulation import HumanoidSim, warn_simulation

__all__ = ["RFCHumanoidVectorEnv", "default_num_threads"]

# Default thread count cap: past a few threads the serial (GIL-bound) per-env Python work, not the
# physics, limits the speed-up, and SB3 / torch want cores of their own between rollouts.
MAX_DEFAULT_THREADS = 4
# Keys of the single env's info that are per-env arrays (kept out of the vector info by default).
_DETAIL_KEYS = ("residual_force", "residual_torque", "residual_point", "joint_torque")
_CONTACT_KEYS = ("contact_pos", "contact_force", "contact_normal_force")
# Attributes that differ per sub-env (get_attr returns one value each); every other attribute
# is shared by all sub-envs and read from the prototype single env.
_PER_ENV_ATTRS = ("ref_index", "np_random", "np_random_seed", "sim", "model", "data")
# Shared attributes that set_attr may change (read at every reset).
_SETTABLE_SHARED = ("start_frame", "init_noise")


def default_num_threads(num_envs: int) -> int:
    """min(num_envs, usable CPU cores, MAX_DEFAULT_THREADS)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(num_envs, cores, MAX_DEFAULT_THREADS))


class RFCHumanoidVectorEnv(gym.vector.VectorEnv):
    """N RFC humanoids stepped together (see the module docstring).

    :param num_envs: N ≥ 1.
    :param num_threads: physics threads (None: :func:`default_num_threads`); capped at N.
    :param autoreset_mode: a ``gymnasium.vector.AutoresetMode`` (or its value string).
    :param vector_info_details: add the residual / contact / joint-torque arrays to the info.
    :param env_kwargs: the single env's kwargs (``RFCHumanoidEnv``'s docstring table), e.g.
        ``clip="cartwheel", residual="explicit"``; ``reference=`` shares a loaded clip.
    """

    metadata = {"render_modes": [], "render_fps": 30, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        num_threads: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        vector_info_details: bool = False,
        **env_kwargs: Any,
    ):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int ≥ 1, got {num_envs!r}")
        try:
            mode = autoreset_mode if isinstance(autoreset_mode, AutoresetMode) else AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode must be one of {[m.value for m in AutoresetMode]} (gymnasium.vector.AutoresetMode), "
                f"got {autoreset_mode!r}"
            ) from None
        if num_threads is None:
            num_threads = default_num_threads(int(num_envs))
        if not isinstance(num_threads, (int, np.integer)) or num_threads < 1:
            raise ValueError(f"num_threads must be an int ≥ 1 or None, got {num_threads!r}")
        self.num_envs = int(num_envs)
        self.num_threads = int(min(num_threads, self.num_envs))
        self.autoreset_mode = mode
        self.vector_info_details = bool(vector_info_details)
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        if env_kwargs.get("render_mode") is not None:
            raise ValueError(
                f"render_mode={env_kwargs['render_mode']!r}: the fast vector env does not render. Render a single env "
                "(gym.make(id, render_mode='rgb_array')), or vectorise with gym.make_vec(..., vectorization_mode='sync')."
            )
        self.render_mode = None

        # Env 0 is a real single env: it validates the kwargs and owns the spaces, the reference
        # and the reward spec; the other cores copy its compiled model (one humanoid build).
        self._proto = proto = RFCHumanoidEnv(**env_kwargs)
        config = proto.config
        self.sims: list[HumanoidSim] = [proto.sim] + [
            HumanoidSim(proto.reference, config, proto.sim.options, template=proto.sim) for _ in range(self.num_envs - 1)
        ]
        self.reference = proto.reference
        self.single_observation_space = proto.observation_space
        self.single_action_space = proto.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        n, ref = self.num_envs, self.reference
        self._num_frames = ref.num_frames
        self._joint_targets = proto.joint_targets  # the zero action's hinge targets (feedforward or not), rad
        self._imitation = proto.reward_function()
        self.ref_index = np.zeros(n, dtype=np.int64)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._rng_seeds: list[int | None] = [None] * n
        self._last_obs = np.zeros((n,) + self.single_observation_space.shape, dtype=np.float32)
        self._autoreset = np.zeros(n, dtype=bool)
        self._needs_reset = True
        # Per-step buffers, one row per env, written by the workers: the reward's inputs (body
        # orientations and vector row, rewards.ImitationReward) and the root height.
        self._xquat = np.zeros((n,) + proto.sim.data.xquat.shape)
        self._reward_vec = np.zeros((n, self._imitation.vector_size))
        self._root_z = np.zeros(n)
        self._deviation = np.zeros(n)  # largest body distance from the reference (m), if it is tested
        self._ok = np.ones(n, dtype=bool)
        self._actions = np.zeros((n,) + self.single_action_space.shape)
        self._details: list[dict[str, Any] | None] = [None] * n
        self._pool = ThreadPoolExecutor(self.num_threads - 1, thread_name_prefix="rfc-physics") if self.num_threads > 1 else None

    # ------------------------------------------------------------------ shared settings
    @property
    def residual_mode(self) -> str:
        return self._proto.residual_mode

    @property
    def num_joint_actions(self) -> int:
        return self._proto.num_joint_actions

    @property
    def residual_body_names(self) -> list[str]:
        return self._proto.residual_body_names

    @property
    def residual_scale(self) -> float:
        return self._proto.residual_scale

    @property
    def residual_bound(self) -> float:
        return self._proto.residual_bound

    @property
    def dt(self) -> float:
        return self._proto.dt

    @property
    def reward_kind(self) -> str:
        return self._proto.reward_kind

    @property
    def observation_structure(self) -> dict[str, slice]:
        return self._proto.observation_structure

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every env (or those in ``options["reset_mask"]``); env i is seeded with
        ``seed + i`` for an int ``seed`` (a list gives one seed per env, None keeps the generators).
        ``options["start_frame"]`` overrides the ``start_frame`` kwarg, as in the single env."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be None, an int or a list of {n} seeds (one per env), got {len(seeds)}")
        options = dict(options or {})
        if "start_frame" in options:  # checked before any env is touched, as the single env does
            options["start_frame"] = check_start_frame(options["start_frame"], self._num_frames, 'options["start_frame"]')
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) with a True value, got {mask!r}")
        rows = np.flatnonzero(mask)
        for i in rows:
            if seeds[i] is not None:
                self._rngs[i], self._rng_seeds[i] = seeding.np_random(seeds[i])
        obs = self._reset_rows(rows, options)
        self._autoreset[rows] = False
        self._needs_reset = False
        frames = np.zeros(n, dtype=np.int64)
        frames[rows] = self.ref_index[rows]
        info = {"frame": frames, "_frame": mask.copy()}
        out = self._last_obs.copy()
        out[rows] = obs
        return out, info

    def _rng(self, i: int) -> np.random.Generator:
        if self._rngs[i] is None:  # as gymnasium.Env.np_random: a random seed on first use
            self._rngs[i], self._rng_seeds[i] = seeding.np_random()
        return self._rngs[i]

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any]) -> np.ndarray:
        """Reference-state initialisation of the envs ``rows``; returns their observations."""
        proto = self._proto
        start = options.get("start_frame", proto.start_frame)
        for i in rows:
            self.ref_index[i], qpos, qvel = initial_state(self.reference, start, proto.init_noise, self._rng(i))
            sim = self.sims[i]
            sim.set_state(qpos, qvel)
            self._observe(i, int(self.ref_index[i]))
        return self._last_obs[rows]

    def _observe(self, i: int, frame: int) -> None:
        """Env ``i``'s observation at reference frame ``frame`` into ``_last_obs[i]`` (as the single env)."""
        proto, sim = self._proto, self.sims[i]
        phase = frame / (self._num_frames - 1) if proto.obs_include_phase else None
        write_observation(sim._qpos, sim._qvel, phase, proto.obs_frame, self._last_obs[i])

    # ------------------------------------------------------------------ step
    def step(self, actions):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        a = self._check_actions(actions)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = self._autoreset.copy()
        else:
            if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
                raise RuntimeError(
                    f"envs {np.flatnonzero(self._autoreset).tolist()} have ended; with autoreset_mode=DISABLED "
                    "reset them with reset(options={'reset_mask': mask}) before stepping"
                )
            resetting = np.zeros(n, dtype=bool)
        active = np.flatnonzero(~resetting)
        self._actions[active] = a[active]
        self._run_physics(active)

        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        self.ref_index[active] += 1
        truncated[active] = self.ref_index[active] >= self._num_frames - 1
        ok = self._ok[active]
        good = active[ok]
        bad = active[~ok]
        spec = self._proto.reward_spec
        term_values = {k: np.zeros(n) for k in spec.weights}
        if good.size:
            # The workers wrote the good envs' observations into _last_obs and their reward inputs.
            sub = slice(None) if good.size == n else good
            total, terms = self._imitation(self._xquat[sub], self._reward_vec[sub], self.ref_index[good])
            rewards[good] = total
            for j, k in enumerate(self._imitation.names):
                term_values[k][good] = terms[:, j]
            terminated[good] = self._root_z[good] < self._proto._min_root_z
        deviated = np.zeros(n, dtype=bool)
        if self._proto.termination_distance is not None and good.size:
            deviated[good] = self._deviation[good] > self._proto.termination_distance
            terminated |= deviated
        # Unstable: the last valid observation, reward 0, terminated (as the single env).
        terminated[bad] = True
        obs = self._last_obs.copy()

        stepped = ~resetting
        info: dict[str, Any] = {"frame": self.ref_index.copy(), "_frame": stepped.copy()}
        unstable = np.zeros(n, dtype=bool)
        unstable[bad] = True
        info["unstable"], info["_unstable"] = unstable, stepped.copy()
        info["deviated"], info["_deviated"] = deviated, stepped.copy()
        for k, v in term_values.items():
            info[f"reward_{k}"], info[f"_reward_{k}"] = v, stepped.copy()
        if self.vector_info_details:
            self._add_detail_info(info, active, stepped)
        self._add_warning_info(info, active)

        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            rows = np.flatnonzero(resetting)
            if rows.size:
                obs[rows] = self._reset_rows(rows, {})
                info["frame"][rows] = self.ref_index[rows]
                info["_frame"][rows] = True
            self._autoreset = done
        elif self.autoreset_mode == AutoresetMode.SAME_STEP:
            rows = np.flatnonzero(done)
            if rows.size:
                final_obs = np.full(n, None, dtype=object)
                for i in rows:
                    final_obs[i] = obs[i].copy()
                final_info = {}
                for key in [k for k in info if not k.startswith("_")]:
                    final_info[key] = info[key].copy()
                    final_info[f"_{key}"] = done.copy()
                    # The step's values of the ended envs move to final_info (gymnasium's layout).
                    info[f"_{key}"] = info[f"_{key}"] & ~done
                obs[rows] = self._reset_rows(rows, {})
                info["frame"][rows] = self.ref_index[rows]
                info["_frame"][rows] = True
                info["final_obs"], info["_final_obs"] = final_obs, done.copy()
                info["final_info"], info["_final_info"] = final_info, done.copy()
        else:
            self._autoreset = done
        return obs, rewards, terminated, truncated, info

    def _check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        shape = self.action_space.shape
        if a.shape != shape:
            p = self._proto
            raise ValueError(
                f"actions have shape {a.shape}, expected {shape}: per env {p.num_joint_actions} joint targets then "
                f"{p.sim.num_residual_actions} residual values ({p.residual_mode})"
            )
        finite = np.isfinite(a)
        if not finite.all():
            bad = np.argwhere(~finite)
            raise ValueError(f"actions contain non-finite values at (env, index) {bad[:10].tolist()}")
        # Anything outside the action Box is clipped, as the single env (and SB3) do.
        return np.clip(a, self.single_action_space.low, self.single_action_space.high)

    def _run_physics(self, active: np.ndarray) -> None:
        """Step the cores ``active``: the calling thread takes the first chunk, the pool the rest."""
        if self._pool is None or active.size < 2:
            self._step_chunk(active)
            return
        chunks = np.array_split(active, min(self.num_threads, active.size))
        futures = [self._pool.submit(self._step_chunk, c) for c in chunks[1:]]
        self._step_chunk(chunks[0])
        for f in futures:
            f.result()  # re-raises a worker's exception here

    def _step_chunk(self, rows: np.ndarray) -> None:
        """Everything per env of one step (the same calls, in the same order, as the single env)."""
        hinges, actions, details = self._joint_targets, self._actions, self.vector_info_details
        reward, xquat, vec, root_z, obs = self._imitation, self._xquat, self._reward_vec, self._root_z, self._last_obs
        proto = self._proto
        body_pos = proto.reference.body_pos if proto.termination_distance is not None else None
        with_phase, obs_frame, last = proto.obs_include_phase, proto.obs_frame, self._num_frames - 1
        ref_index = self.ref_index.tolist()
        for i in rows.tolist():
            sim = self.sims[i]
            nxt = ref_index[i] + 1
            sim.apply_action(actions[i], hinges[nxt])
            ok = sim.simulate()
            self._ok[i] = ok
            if details:
                res = sim.residual_state()
                cpos, cforce, cnormal = sim.contacts()
                self._details[i] = {
                    "residual_force": res.force, "residual_torque": res.torque, "residual_point": res.point,
                    "joint_torque": sim.joint_torque(),
                    "contact_pos": cpos, "contact_force": cforce, "contact_normal_force": cnormal,
                }
            if ok:
                sim.refresh()
                xquat[i] = sim._xquat
                reward.write_vector(sim._qpos, sim._qvel, sim._xpos, sim._subtree_com, vec[i])
                root_z[i] = sim._qpos[2]
                if body_pos is not None:
                    self._deviation[i] = body_deviation(sim._xpos, body_pos[nxt])
                write_observation(sim._qpos, sim._qvel, nxt / last if with_phase else None, obs_frame, obs[i])

    def _add_warning_info(self, info: dict[str, Any], active: np.ndarray) -> None:
        """``mujoco_warnings`` (object array (N,) of text tuples, masked) where a core raised a MuJoCo
        warning for the first time in its episode, and a SimulationWarning each, as the single env."""
        warned = [i for i in active.tolist() if self.sims[i].last_warnings]
        if not warned:
            return
        texts = np.full(self.num_envs, None, dtype=object)
        mask = np.zeros(self.num_envs, dtype=bool)
        name = self.spec.id if self.spec is not None else type(self).__name__
        for i in warned:
            texts[i], mask[i] = self.sims[i].last_warnings, True
            warn_simulation(self.sims[i].last_warnings, f"{name} (env {i})")
        info["mujoco_warnings"], info["_mujoco_warnings"] = texts, mask

    def _add_detail_info(self, info: dict[str, Any], active: np.ndarray, stepped: np.ndarray) -> None:
        n = self.num_envs
        first = self._details[active[0]] if active.size else None
        for key in _DETAIL_KEYS:
            shape = np.shape(first[key]) if first is not None else (0,)
            arr = np.zeros((n,) + shape)
            for i in active:
                arr[i] = self._details[i][key]
            info[key], info[f"_{key}"] = arr, stepped.copy()
        for key in _CONTACT_KEYS:
            arr = np.full(n, None, dtype=object)
            for i in active:
                arr[i] = self._details[i][key]
            info[key], info[f"_{key}"] = arr, stepped.copy()

    # ------------------------------------------------------------------ attributes
    def env_attr(self, name: str, index: int) -> Any:
        """Sub-env ``index``'s value of attribute ``name`` (per-env state, else the shared value)."""
        if name in _PER_ENV_ATTRS:
            if name == "ref_index":
                return int(self.ref_index[index])
            if name == "np_random":
                return self._rng(index)
            if name == "np_random_seed":
                self._rng(index)
                return self._rng_seeds[index]
            sim = self.sims[index]
            return sim if name == "sim" else getattr(sim, name)
        if hasattr(self, name) and name not in ("observation_space", "action_space"):
            return getattr(self, name)
        if hasattr(self._proto, name):
            return getattr(self._proto, name)
        raise AttributeError(f"RFC humanoid envs have no attribute {name!r}")

    def get_attr(self, name: str) -> tuple[Any, ...]:
        return tuple(self.env_attr(name, i) for i in range(self.num_envs))

    def set_attr(self, name: str, values: Any) -> None:
        """Per env: ``ref_index``; shared by all envs (one value): ``start_frame``, ``init_noise``
        (used from the next reset on)."""
        if name == "ref_index":
            vals = values if isinstance(values, (list, tuple, np.ndarray)) else [values] * self.num_envs
            if len(vals) != self.num_envs:
                raise ValueError(f"set_attr('ref_index', …) needs {self.num_envs} values, got {len(vals)}")
            checked = [check_start_frame(v, self._num_frames, "ref_index") for v in vals]
            if "random" in checked:
                raise ValueError("ref_index must be integer frame indices, not 'random'")
            self.ref_index[:] = np.asarray(checked, dtype=np.int64)
            return
        if name not in _SETTABLE_SHARED:
            raise AttributeError(f"set_attr supports 'ref_index' and {list(_SETTABLE_SHARED)}, not {name!r}")
        vals = list(values) if isinstance(values, (list, tuple)) else [values]
        if any(v != vals[0] for v in vals):
            raise ValueError(f"{name!r} is shared by all envs of an RFCHumanoidVectorEnv; got different values {vals}")
        # The same checks as the single env's constructor.
        if name == "start_frame":
            value = check_start_frame(vals[0], self._num_frames)
        else:
            value = check_number(name, vals[0], 0.0, unit="rad, rad/s, m/s", high=np.pi)
        setattr(self._proto, name, value)

    def close_extras(self, **kwargs: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)
