"""Extended motion synthesis: an RFC env whose reference is proposed, as it goes, by the CVAE
kinematic policy (RFC, Yuan & Kitani 2020, Algorithm 1) instead of a recorded clip.

Every ``f`` steps (``f`` = the CVAE's ``future_frames``) the wrapper

1. draws ``z ~ N(0, I)`` from its own ``torch.Generator`` (seeded by ``reset(seed=...)``, so the
   same seed gives the same codes);
2. turns the humanoid's **own** last ``p`` simulated frames (a ring buffer of ``qpos``/``qvel``)
   into heading-invariant states ``x`` (:func:`rfc_gym.kinematic.state.qpos_qvel_to_states`) and
   decodes the next ``f`` target states ``x̂_{t+1..t+f} = κ_ψ(x_{t-p+1..t}, z)``;
3. places them in the world, starting at the humanoid's current root x-y and heading yaw
   (:func:`~rfc_gym.kinematic.state.continuation_to_qpos`; velocities by
   :func:`~rfc_gym.kinematic.state.states_to_qvel`), computes their forward kinematics
   (:func:`rfc_gym.mocap.reference.reference_from_qpos`) and hands the env this **window**
   (:meth:`RFCHumanoidEnv.set_reference`), so the env's reward, PD targets and fall termination
   track ``x̂``.

Window layout (``f + 2`` frames, ``env.unwrapped.ref_index`` runs 0 … f through it):

* frame 0: the target of the current time (the previous window's frame ``f``; right after a
  reset: the humanoid's reset state). It is never a reward target again, but it is a target
  height, so the fall threshold stays "the lowest target root height − margin" (a frame 0
  copied from the humanoid itself would let a sinking humanoid lower its own threshold);
* frames 1 … f: the decoded continuation; the reward of the k-th step after a swap is against
  frame k;
* frame f + 1: a copy of frame f. The env truncates when ``ref_index`` reaches its last frame;
  with this spare frame that never happens before the wrapper swaps in the next window, right
  after the f-th step.

At reset the wrapper puts the mocap clip back (the env picks its start frame from it,
``start_frame`` as usual), and the past buffer is the ``p − 1`` clip frames before the start
frame (the first clip frame repeated where the clip has fewer) followed by the humanoid's reset
state.

**Reward.** The env's imitation reward against the window, always the heading-frame ("local",
EgoPose) kind: a window is re-anchored at the humanoid every ``f`` steps, so world-frame
positions of the targets carry no information. An env made with another reward kind is switched
by setting ``env.unwrapped.reward_kind = "local"`` and ``env.unwrapped.reward_spec =
REWARDS["local"]`` (the two attributes the env's reward reads). :class:`ResidualRegularizer`
may be applied on top as usual (``ResidualRegularizer(KinematicPolicyTargets(env))``).

**Episodes.** ``terminated``: the env's own (root below the window's lowest root height −
``termination_margin``, or an unstable simulation); ``truncated`` after ``horizon`` steps
(default 900 = 30 s at 30 Hz), independent of the clip's length (or when an inner wrapper such
as ``TimeLimit`` truncates).

**Observation** (float32; :attr:`KinematicPolicyTargets.observation_structure`), the paper's
``(x, x̂, z)``:

=============  ========  ===================================================================
key            size      meaning
=============  ========  ===================================================================
``x``          n_obs     the env's own observation (its ``observation_structure``) without
                         the ``phase`` entry (a clip phase means nothing here)
``x_hat``      D         state of the NEXT target frame (the one the next action is rewarded
                         against), :mod:`rfc_gym.kinematic.state` layout: root height (world
                         m), heading-free root rot6d, hinge angles (rad), root linear /
                         angular velocity (m/s, rad/s) and hinge velocities in that target's
                         own heading frame; recomputed from the window's qpos/qvel, so the
                         rot6d is orthonormal
``x_hat_root`` 3         where that target's root is relative to the simulated root: Δx, Δy
                         (m) of the target root position minus the simulated one, in the
                         SIMULATED root's heading frame, and Δyaw = target heading yaw −
                         simulated heading yaw (rad, wrapped to [−π, π))
``z``          z_dim     the latent code of the window the next step belongs to
=============  ========  ===================================================================

``info`` gains ``cvae_z_resampled`` (True on the reset and on every step after which a new
``z`` was drawn and a new window set: steps f, 2f, … since reset, also on a terminating step,
so the last observation is well-formed; never on an unstable step, whose observation is the
previous one), ``cvae_window_step`` (steps since the last resample, 0 … f − 1: 0 right after
a resample) and ``synthesis_step`` (steps since reset).

Attributes (reach them through outer wrappers with ``env.get_wrapper_attr(name)``):
``observation_structure``, ``x_structure``, ``x_hat_structure``, ``z`` (current code),
``window`` (the current reference window), ``clip_reference`` (the mocap clip),
``past_states()`` (the CVAE's next condition), ``cvae``, ``past_frames``, ``future_frames``,
``horizon``.

Training from RL Zoo / ``rfc-gym train``: the env ids ``RFCHumanoidSynthesis-{Implicit,
Explicit,NoResidual}-v0`` (entry point :func:`make_synthesis_env`, registered by
``import rfc_gym``) take the CVAE as ``cvae_model`` (a ``rfc-gym cvae train`` output directory or its
``cvae.pt``), e.g. ``--env-kwargs cvae_model:"'runs/cvae'" clip:"'cartwheel'"``.
"""

from __future__ import annotations

import math
import os
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from rfc_gym import ENV_IDS, SYNTHESIS_ENV_IDS, math3d
from rfc_gym.config import REWARDS
from rfc_gym.kinematic.model import CVAE
from rfc_gym.kinematic.state import (
    continuation_to_qpos,
    qpos_qvel_to_states,
    state_dim,
    state_structure,
    states_to_qvel,
)
from rfc_gym.mocap.reference import ReferenceMotion, reference_from_qpos

__all__ = [
    "DEFAULT_HORIZON",
    "SYNTHESIS_ENV_IDS",
    "KinematicPolicyTargets",
    "make_synthesis_env",
]

#: Default episode length in env steps: 30 s at 30 Hz (RFC's synthesis evaluations run this long).
DEFAULT_HORIZON = 900
#: Reward kind the synthesis tracks its targets with (see the module docstring).
SYNTHESIS_REWARD = "local"
#: Mixed into the reset seed before it seeds the latent-code generator, so the z stream is not
#: the same random stream as anything else seeded with that number.
_Z_SEED_SALT = 0x5EED_CAE
#: Allowed mismatch (s) between the env step and the CVAE's frame period.
_DT_TOLERANCE = 1e-9
#: RFC env id of each residual mode (the inverse of ``rfc_gym.ENV_IDS``).
_RFC_IDS = {mode: env_id for env_id, mode in ENV_IDS.items()}


def _wrap_angle(a: float) -> float:
    """Angle (rad) wrapped to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _load_model(model: CVAE | str | os.PathLike) -> CVAE:
    if isinstance(model, CVAE):
        return model
    from rfc_gym.kinematic.train import load_cvae  # tensorboard / tqdm stay unimported until needed

    return load_cvae(model)


class KinematicPolicyTargets(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Make an RFC env track motion the CVAE kinematic policy proposes from the humanoid's own
    past (see the module docstring for the window, reward, observation and episode rules).

    :param env: an RFC humanoid env (``env.unwrapped`` an :class:`RFCHumanoidEnv`), any
        residual mode, stepping at the CVAE's frame rate (30 Hz).
    :param model: a trained :class:`~rfc_gym.kinematic.model.CVAE`, an output directory of
        ``rfc-gym cvae train`` or a ``cvae.pt`` checkpoint (loaded with ``load_cvae``).
    :param horizon: episode length in steps (truncation), ≥ 1.
    :param seed: seeds the latent-code generator when the first ``reset`` gets no seed
        (None: fresh entropy). ``reset(seed=s)`` always reseeds it from ``s``.
    :param device: torch device the CVAE runs on (codes are always drawn on the CPU, so a
        seed gives the same codes on every device).
    """

    def __init__(
        self,
        env: gym.Env,
        model: CVAE | str | os.PathLike,
        horizon: int = DEFAULT_HORIZON,
        seed: int | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        # Recorded so that env.spec can remake the wrapped env (gym.make(env.spec)).
        gym.utils.RecordConstructorArgs.__init__(self, model=model, horizon=horizon, seed=seed, device=str(device))
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        missing = [a for a in ("set_reference", "reference", "ref_index", "sim", "dt", "observation_structure") if not hasattr(base, a)]
        if missing:
            raise TypeError(
                f"KinematicPolicyTargets needs an RFCHumanoidEnv (rfc_gym.envs.humanoid_env) underneath; "
                f"{type(base).__name__} lacks {missing}. Wrap gym.make('RFCHumanoid-Implicit-v0', ...)"
            )
        if int(horizon) < 1:
            raise ValueError(f"horizon must be ≥ 1 step, got {horizon}")
        self.horizon = int(horizon)
        self.device = torch.device(device)
        self.cvae: CVAE = _load_model(model).to(self.device).eval()
        cfg = self.cvae.config
        self.past_frames, self.future_frames, self.z_dim = int(cfg.past_frames), int(cfg.future_frames), int(cfg.z_dim)
        model_nq, model_nv = base.model.nq, base.model.nv
        if cfg.state_dim != state_dim(model_nq, model_nv) or cfg.nq not in (0, model_nq):
            raise ValueError(
                f"the CVAE was trained on states of size {cfg.state_dim} (nq={cfg.nq}) but this env's humanoid "
                f"has nq={model_nq}, state size {state_dim(model_nq, model_nv)}; train the CVAE on clips of the "
                "env's skeleton (rfc-gym cvae train --skeleton ...)"
            )
        self.clip_reference: ReferenceMotion = base.reference
        fps = float(self.clip_reference.fps)
        if abs(base.dt - 1.0 / fps) > _DT_TOLERANCE:
            raise ValueError(
                f"the env steps {base.dt:.6f} s but the CVAE's frames are 1/{fps:g} s apart; make the env "
                "with the default frame_skip (one step per reference frame)"
            )
        if base.reward_kind != SYNTHESIS_REWARD:
            # The two attributes RFCHumanoidEnv._reward reads (module docstring).
            base.reward_kind = SYNTHESIS_REWARD
            base.reward_spec = REWARDS[SYNTHESIS_REWARD]
        self._x_struct = dict(base.observation_structure)
        self._phase = self._x_struct.pop("phase", None)
        n_x = sum(s.stop - s.start for s in self._x_struct.values())
        # Keep the env's blocks in order without the phase (it is the last block when present).
        self._x_keep = slice(0, n_x)
        if self._phase is not None and self._phase.start != n_x:
            raise ValueError("expected the env observation's phase entry to be its last block")
        d = cfg.state_dim
        self.observation_structure: dict[str, slice] = {
            "x": slice(0, n_x),
            "x_hat": slice(n_x, n_x + d),
            "x_hat_root": slice(n_x + d, n_x + d + 3),
            "z": slice(n_x + d + 3, n_x + d + 3 + self.z_dim),
        }
        #: Layout of the ``x_hat`` block (:func:`rfc_gym.kinematic.state.state_structure`).
        self.x_hat_structure: dict[str, slice] = state_structure(model_nq, model_nv)
        #: Layout of the ``x`` block (the env's observation layout without ``phase``).
        self.x_structure: dict[str, slice] = self._x_struct
        total = self.observation_structure["z"].stop
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(total,), dtype=np.float32)
        self._init_seed = seed
        self._gen = torch.Generator(device="cpu")
        self._seeded = False
        self._past_qpos = np.zeros((self.past_frames, model_nq))
        self._past_qvel = np.zeros((self.past_frames, model_nv))
        self._z = np.zeros(self.z_dim)
        self._window: ReferenceMotion | None = None
        self._last_obs = np.zeros(total, dtype=np.float32)
        self._t = 0  # steps since reset
        self._k = 0  # steps since the window was set

    # ----------------------------------------------------------------- properties
    @property
    def z(self) -> np.ndarray:
        """The current latent code (z_dim,), a copy."""
        return self._z.copy()

    @property
    def window(self) -> ReferenceMotion | None:
        """The reference window the env tracks now (``env.unwrapped.reference``)."""
        return self._window

    # ----------------------------------------------------------------- seeding
    def _seed_generator(self, seed: int | None) -> None:
        ss = np.random.SeedSequence(None if seed is None else [int(seed), _Z_SEED_SALT])
        self._gen.manual_seed(int(ss.generate_state(1, np.uint64)[0]))
        self._seeded = True

    # ----------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._seed_generator(seed)
        elif not self._seeded:
            self._seed_generator(self._init_seed)
        base = self.env.unwrapped
        base.set_reference(self.clip_reference, 0)  # the start frame is drawn from the mocap clip
        obs, info = self.env.reset(seed=seed, options=options)
        start = int(base.ref_index)
        p = self.past_frames
        idx = np.clip(np.arange(start - p + 1, start + 1), 0, None)
        self._past_qpos[:] = self.clip_reference.qpos[idx]
        self._past_qvel[:] = self.clip_reference.qvel[idx]
        # The last past frame is the humanoid itself (it differs from the clip frame by init noise).
        self._past_qpos[-1] = base.data.qpos
        self._past_qvel[-1] = base.data.qvel
        self._t = 0
        cur = (base.data.qpos.copy(), base.data.qvel.copy())
        self._new_window(cur)
        info = dict(info)
        info.update(cvae_z_resampled=True, cvae_window_step=0, synthesis_step=0)
        self._last_obs = self._observation(obs)
        return self._last_obs.copy(), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        self._k += 1
        info = dict(info)
        resampled = False
        truncated = bool(truncated) or self._t >= self.horizon
        if info.get("unstable", False):
            # The simulation blew up: the env returned its last valid observation; so do we.
            info.update(cvae_z_resampled=False, cvae_window_step=self._k, synthesis_step=self._t)
            return self._last_obs.copy(), reward, bool(terminated), truncated, info
        self._push_sim_state()
        if self._k >= self.future_frames:  # also after a fall: the state is valid, the obs well-formed
            w = self._window
            self._new_window((w.qpos[self._k].copy(), w.qvel[self._k].copy()))
            resampled = True
        info.update(cvae_z_resampled=resampled, cvae_window_step=self._k, synthesis_step=self._t)
        self._last_obs = self._observation(obs)
        return self._last_obs.copy(), reward, bool(terminated), truncated, info

    # ----------------------------------------------------------------- helpers
    def _push_sim_state(self) -> None:
        d = self.env.unwrapped.data
        self._past_qpos = np.roll(self._past_qpos, -1, axis=0)
        self._past_qvel = np.roll(self._past_qvel, -1, axis=0)
        self._past_qpos[-1] = d.qpos
        self._past_qvel[-1] = d.qvel

    def past_states(self) -> np.ndarray:
        """States ``x (p, D)`` of the humanoid's last ``p`` frames (oldest first): the CVAE's
        condition at the next resample."""
        return qpos_qvel_to_states(self._past_qpos, self._past_qvel)

    def _new_window(self, current_target: tuple[np.ndarray, np.ndarray]) -> None:
        """Draw z, decode f frames from the simulated past, set the env's reference window."""
        base = self.env.unwrapped
        past_x = self.past_states()
        z = torch.randn(1, self.z_dim, generator=self._gen, dtype=torch.float32)
        with torch.no_grad():
            past_t = torch.as_tensor(past_x, dtype=torch.float32, device=self.device)[None]
            fut_x = self.cvae.decode(past_t, z.to(self.device))[0].cpu().double().numpy()
        dt = 1.0 / float(self.clip_reference.fps)
        fut_qpos = continuation_to_qpos(self._past_qpos[-1], past_x[-1], fut_x, dt)
        fut_qvel = states_to_qvel(fut_x, fut_qpos)
        q0, v0 = current_target
        qpos = np.concatenate([q0[None], fut_qpos, fut_qpos[-1:]], axis=0)
        qvel = np.concatenate([v0[None], fut_qvel, fut_qvel[-1:]], axis=0)
        clip = self.clip_reference
        self._window = reference_from_qpos(
            qpos, qvel, base.model, clip_name=f"cvae:{clip.clip_name}", fps=clip.fps,
            skeleton_path=clip.skeleton_path, reward_kind=SYNTHESIS_REWARD,
        )
        base.set_reference(self._window, 0)
        self._z = z[0].double().numpy()
        self._k = 0

    def _observation(self, env_obs: np.ndarray) -> np.ndarray:
        base = self.env.unwrapped
        w = self._window
        j = min(base.ref_index + 1, w.num_frames - 1)
        tq, tv = w.qpos[j], w.qvel[j]
        x_hat = qpos_qvel_to_states(tq, tv)
        sq = base.data.qpos
        yaw = float(math3d.heading_yaw(sq[3:7]))
        dxy = tq[0:2] - sq[0:2]
        c, s = math.cos(yaw), math.sin(yaw)
        root = np.array([c * dxy[0] + s * dxy[1], -s * dxy[0] + c * dxy[1],
                         _wrap_angle(float(math3d.heading_yaw(tq[3:7])) - yaw)])
        x = np.asarray(env_obs, dtype=np.float32)[self._x_keep]
        return np.concatenate([x, x_hat, root, self._z]).astype(np.float32)


def make_synthesis_env(
    cvae_model: CVAE | str | os.PathLike,
    residual: str = "implicit",
    clip: str = "cartwheel",
    horizon: int = DEFAULT_HORIZON,
    seed: int | None = None,
    device: str = "cpu",
    reward: str = SYNTHESIS_REWARD,
    obs_include_phase: bool = False,
    **env_kwargs: Any,
) -> KinematicPolicyTargets:
    """``KinematicPolicyTargets(gym.make(RFC id of residual, clip=clip, ...), cvae_model)``.

    The entry point of the ``RFCHumanoidSynthesis-*-v0`` ids. ``clip`` gives the start poses
    (and the first ``p`` past frames); ``env_kwargs`` go to the RFC env (see
    ``rfc_gym.envs.humanoid_env``); the phase is left out of the env observation by default.
    """
    if residual not in _RFC_IDS:
        raise ValueError(f"residual must be one of {sorted(_RFC_IDS)}, got {residual!r}")
    inner = gym.make(
        _RFC_IDS[residual], clip=clip, reward=reward, obs_include_phase=obs_include_phase,
        disable_env_checker=True, **env_kwargs,
    )
    return KinematicPolicyTargets(inner, cvae_model, horizon=horizon, seed=seed, device=device)
