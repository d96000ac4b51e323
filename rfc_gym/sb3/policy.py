"""The RFC paper's PPO actor-critic for Stable-Baselines3.

What the paper specifies, and how each point is realised here:

* **Separate actor and critic MLPs (512, 256), ReLU.** ``net_arch=dict(pi=[512, 256],
  vf=[512, 256])`` and ``activation_fn=nn.ReLU`` are the defaults, and the features extractor
  (a plain ``FlattenExtractor``) is *not* shared (``share_features_extractor=False``): SB3 then
  builds one extractor for the actor and one for the critic, and ``MlpExtractor`` has had no
  shared layers since SB3 1.8, so no parameter is common to actor and critic.
* **Diagonal Gaussian with a fixed standard deviation of 0.1.** ``log_std`` is filled with
  ``log_std_init = ln 0.1``, has ``requires_grad=False`` and is left out of every optimizer
  param group, so no update can move it. It is still a registered ``nn.Parameter`` and therefore
  part of the ``state_dict``: save / load restores it unchanged.
* **Actor learning rate 5e-5, critic learning rate 3e-4.** SB3 overwrites the ``lr`` of *every*
  param group with the algorithm's schedule value before each update
  (``BaseAlgorithm._update_learning_rate``), so per-group learning rates cannot be stored in
  ``lr``. Instead:

  - the algorithm's ``learning_rate`` (constant or schedule) **is the actor's learning rate**:
    set ``learning_rate: 5.0e-5`` (the paper's value, :data:`PAPER_POLICY_LR`);
  - every param group carries an ``lr_scale``; the actor group has 1, the critic group has
    ``value_lr_ratio`` (default 6 = 3e-4 / 5e-5);
  - :class:`LRScaledAdam` multiplies each group's ``lr`` by its ``lr_scale`` for the duration of
    ``step()`` and restores it afterwards, so whatever SB3 (or a schedule) writes into ``lr`` is
    the actor value and the critic always runs at ``value_lr_ratio`` times it.

  Alternatively pass ``value_lr`` (the critic's absolute learning rate at the start of
  training); the ratio is then ``value_lr / learning_rate(progress_remaining=1)`` and a schedule
  scales both alike.

* **Gradient-norm clipping of the actor only, at 40** (the original RFC code clipped the policy
  network's gradient norm at 40 and never the critic's). Every param group may carry a
  ``max_grad_norm``; :class:`GradClipMixin` clips each such group's gradient (its own L2 norm,
  ``torch.nn.utils.clip_grad_norm_``) inside ``step()``, before the update. The actor group gets
  ``actor_max_grad_norm`` (default 40, :data:`PAPER_ACTOR_MAX_GRAD_NORM`), the critic group
  ``critic_max_grad_norm`` (default None: never clipped). SB3's PPO clips the norm of *all*
  parameters together at ``max_grad_norm`` (default 0.5) before calling ``step()``; with
  0.5 every gradient here is scaled by ~0.035, so the recipe (``zoo_configs/ppo.yml``) sets
  ``max_grad_norm`` to a value that never binds and leaves clipping to the policy's optimizer.
  The pre-clip norms of each group are kept (:meth:`GradClipMixin.pop_grad_norm_stats`) and
  logged per update as ``train/actor_grad_norm`` and ``train/actor_clip_fraction``.

* **Optional bfloat16 matrix products** (``compute_dtype="bfloat16"``, not the default): every
  network evaluation (rollout, update, ``predict``) runs under ``torch.autocast`` with bfloat16,
  so the linear layers multiply in bfloat16 (fp32 accumulation, fp32 weights, fp32 optimizer);
  the Gaussian's log-density, the losses and everything after the networks stay float32. The
  rollout and the update evaluate the same function, so PPO's ratio is exact at the start of an
  update. On CPUs with AMX / AVX512-BF16 the PPO update takes about half the time
  (BENCHMARKS.md, "Train throughput"); elsewhere bfloat16 is emulated and slower. It changes the
  policy's numerics (the action mean carries ~3 significant digits, against a 0.1 std), so it is
  opt-in and float32 reproduces the paper's setting.

RL Zoo (rl_zoo3 2.9) imports a policy given as a dotted path and ``eval``\\ s a
``policy_kwargs`` string in a namespace that has ``nn`` and ``th``::

    RFCHumanoid-Explicit-v0:
      policy: 'rfc_gym.sb3.policy.RFCPolicy'
      learning_rate: !!float 5e-5          # actor lr; critic = value_lr_ratio x this
      policy_kwargs: "dict(value_lr_ratio=6.0, actor_max_grad_norm=40.0)"
      max_grad_norm: !!float 1e10          # SB3's joint clip off (see above)
"""

from __future__ import annotations

import math
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

__all__ = [
    "PAPER_POLICY_LR",
    "PAPER_VALUE_LR",
    "PAPER_ACTION_STD",
    "PAPER_NET_ARCH",
    "COMPUTE_DTYPES",
    "PAPER_ACTOR_MAX_GRAD_NORM",
    "LRScaleMixin",
    "GradClipMixin",
    "LRScaledAdam",
    "RFCPolicy",
    "gaussian_log_prob",
]

#: Actor (policy) learning rate of the RFC paper; use it as the algorithm's ``learning_rate``.
PAPER_POLICY_LR: float = 5e-5
#: Critic (value) learning rate of the RFC paper.
PAPER_VALUE_LR: float = 3e-4
#: Fixed standard deviation of the Gaussian policy, in normalised action units ([-1, 1]).
PAPER_ACTION_STD: float = 0.1
#: Hidden layer sizes of the separate actor and critic MLPs.
PAPER_NET_ARCH: dict[str, list[int]] = {"pi": [512, 256], "vf": [512, 256]}
#: Gradient-norm limit of the actor (policy) network in the original RFC code; the critic's
#: gradient was never clipped there.
PAPER_ACTOR_MAX_GRAD_NORM: float = 40.0
#: Adam epsilon SB3 uses for its own default Adam (it only applies it to ``th.optim.Adam``
#: itself, so we apply it to our subclass explicitly to keep SB3's numerics).
SB3_ADAM_EPS: float = 1e-5

#: ``compute_dtype`` values: the dtype of the networks' matrix products.
COMPUTE_DTYPES: dict[str, th.dtype] = {"float32": th.float32, "bfloat16": th.bfloat16}

#: Name of the per-param-group multiplier honoured by :class:`LRScaleMixin`.
LR_SCALE_KEY = "lr_scale"
#: Name of the per-param-group gradient-norm limit honoured by :class:`GradClipMixin`.
MAX_GRAD_NORM_KEY = "max_grad_norm"
#: Names given to the two param groups (stored in the group dict for inspection / logging).
ACTOR_GROUP = "actor"
CRITIC_GROUP = "critic"


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_log_prob(actions: th.Tensor, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
    """Log-density of a diagonal Gaussian, summed over the last axis (as ``torch.distributions.Normal``
    computes it, then SB3's ``sum_independent_dims``)."""
    var = th.exp(2.0 * log_std)
    return (-((actions - mean) ** 2) / (2.0 * var) - log_std - _HALF_LOG_2PI).sum(dim=-1)


class LRScaleMixin:
    """Optimizer mixin: each param group's effective lr is ``group["lr"] * group["lr_scale"]``.

    SB3 (and any schedule) keeps writing one value into every group's ``lr``; the multiplier is
    applied only inside :meth:`step`, and ``lr`` is restored afterwards so that what SB3 reads
    back and logs is its own value. Groups without ``lr_scale`` use 1.
    """

    param_groups: list[dict[str, Any]]

    def step(self, closure: Any = None) -> Any:  # type: ignore[override]
        saved = [group["lr"] for group in self.param_groups]
        try:
            for group in self.param_groups:
                group["lr"] = group["lr"] * group.get(LR_SCALE_KEY, 1.0)
            return super().step(closure)  # type: ignore[misc]
        finally:
            for group, lr in zip(self.param_groups, saved):
                group["lr"] = lr

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Load moments and hyper-parameters, but keep the ``lr_scale`` set at construction.

        The scales come from the policy's constructor arguments (``value_lr_ratio``); a
        checkpoint must not silently override them (e.g. when a run is resumed with a new ratio).
        """
        scales = [group.get(LR_SCALE_KEY, 1.0) for group in self.param_groups]
        super().load_state_dict(state_dict)  # type: ignore[misc]
        for group, scale in zip(self.param_groups, scales):
            group[LR_SCALE_KEY] = scale


class GradClipMixin:
    """Optimizer mixin: each param group with a ``max_grad_norm`` (not None) has its gradient
    clipped to that L2 norm (the group's own norm, :func:`torch.nn.utils.clip_grad_norm_`) at the
    start of :meth:`step`; groups without one are stepped with their gradient as it is.

    Clipping inside ``step()`` (rather than in the algorithm's train loop) keeps SB3's PPO
    unmodified: it calls ``zero_grad``, ``backward``, its own all-parameter clip, then ``step``.
    Per clipped group (``name`` = the group's ``"name"``, else its index) the pre-clip norms are
    summarised (sum, max, steps clipped, steps) until :meth:`pop_grad_norm_stats` collects them.
    """

    param_groups: list[dict[str, Any]]

    def step(self, closure: Any = None) -> Any:  # type: ignore[override]
        stats: dict[Any, list[float]] = self.__dict__.setdefault("_grad_norm_stats", {})
        for index, group in enumerate(self.param_groups):
            limit = group.get(MAX_GRAD_NORM_KEY)
            if limit is None:
                continue
            grads = [p for p in group["params"] if p.grad is not None]
            if not grads:
                continue
            norm = float(th.nn.utils.clip_grad_norm_(grads, float(limit)))
            entry = stats.setdefault(group.get("name", index), [0.0, 0.0, 0.0, 0.0])
            entry[0] += norm
            entry[1] = max(entry[1], norm)
            entry[2] += float(norm > float(limit))
            entry[3] += 1.0
        return super().step(closure)  # type: ignore[misc]

    def pop_grad_norm_stats(self) -> dict[Any, dict[str, float]]:
        """Per clipped group since the last call: ``mean_norm`` and ``max_norm`` (pre-clip L2
        norms), ``clip_fraction`` (share of steps whose norm exceeded the limit) and ``steps``;
        then starts over."""
        stats: dict[Any, list[float]] = self.__dict__.get("_grad_norm_stats", {})
        out = {
            name: {"mean_norm": total / steps, "max_norm": peak, "clip_fraction": clipped / steps, "steps": steps}
            for name, (total, peak, clipped, steps) in stats.items()
        }
        self.__dict__["_grad_norm_stats"] = {}
        return out

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Load moments and hyper-parameters, but keep the ``max_grad_norm`` set at construction
        (the policy's ``actor_max_grad_norm`` / ``critic_max_grad_norm``, not the checkpoint's)."""
        limits = [group.get(MAX_GRAD_NORM_KEY) for group in self.param_groups]
        super().load_state_dict(state_dict)  # type: ignore[misc]
        for group, limit in zip(self.param_groups, limits):
            group[MAX_GRAD_NORM_KEY] = limit


class LRScaledAdam(GradClipMixin, LRScaleMixin, th.optim.Adam):
    """``torch.optim.Adam`` whose param groups honour an ``lr_scale`` multiplier and a
    ``max_grad_norm`` limit (clipped first, then stepped at the scaled lr)."""


class RFCPolicy(ActorCriticPolicy):
    """PPO actor-critic of the RFC paper: separate ReLU MLPs, fixed std, per-network lr.

    Observations are flattened (no shared layers); actions are a diagonal Gaussian over the
    normalised action in [-1, 1] with a fixed standard deviation ``exp(log_std_init)``
    (0.1 by default).

    :param observation_space: any space ``FlattenExtractor`` accepts.
    :param action_space: a ``Box`` (continuous actions only).
    :param lr_schedule: the algorithm's learning-rate schedule = the **actor's** learning rate.
    :param value_lr_ratio: critic lr / actor lr (default 6 = 3e-4 / 5e-5, the paper's values).
        Mutually exclusive with ``value_lr``.
    :param value_lr: the critic's absolute learning rate at the start of training; the ratio is
        ``value_lr / lr_schedule(1)``. Mutually exclusive with ``value_lr_ratio``.
    :param net_arch: ``dict(pi=[...], vf=[...])``; default (512, 256) for both.
    :param activation_fn: default ``nn.ReLU``.
    :param log_std_init: log of the fixed action std (default ``ln 0.1``); never trained.
    :param share_features_extractor: default False (actor and critic share nothing).
    :param compute_dtype: ``"float32"`` (default) or ``"bfloat16"``: the dtype the actor's and
        critic's layers multiply in (``torch.autocast``); see the module docstring.
    :param actor_max_grad_norm: L2 limit on the actor's gradient, applied in every optimizer
        step (default 40, the original RFC's); None: not clipped.
    :param critic_max_grad_norm: the same for the critic (default None: never clipped, as in the
        original).
    :param optimizer_class: must honour ``lr_scale`` (subclass :class:`LRScaleMixin`) and, when a
        gradient limit is set, ``max_grad_norm`` (:class:`GradClipMixin`); default
        :class:`LRScaledAdam`.
    Other arguments are those of ``ActorCriticPolicy``; gSDE (``use_sde=True``) is refused because
    its std is state dependent, not fixed.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        *,
        value_lr_ratio: float | None = None,
        value_lr: float | None = None,
        log_std_init: float = math.log(PAPER_ACTION_STD),
        share_features_extractor: bool = False,
        compute_dtype: str = "float32",
        actor_max_grad_norm: float | None = PAPER_ACTOR_MAX_GRAD_NORM,
        critic_max_grad_norm: float | None = None,
        use_sde: bool = False,
        optimizer_class: type[th.optim.Optimizer] = LRScaledAdam,
        optimizer_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise ValueError(
                f"RFCPolicy needs a continuous Box action space (diagonal Gaussian), got "
                f"{action_space!r}; use SB3's MlpPolicy for discrete actions."
            )
        if use_sde:
            raise ValueError(
                "RFCPolicy has a fixed action std; gSDE (use_sde=True) makes it state dependent. "
                "Remove use_sde from the hyper-parameters (or use SB3's MlpPolicy for gSDE)."
            )
        if not (isinstance(optimizer_class, type) and issubclass(optimizer_class, LRScaleMixin)):
            raise ValueError(
                f"optimizer_class={optimizer_class!r} does not honour per-group 'lr_scale', so the "
                "critic would train at the actor's learning rate. Use "
                "rfc_gym.sb3.policy.LRScaledAdam, or a class deriving from LRScaleMixin."
            )
        for name, limit in (("actor_max_grad_norm", actor_max_grad_norm), ("critic_max_grad_norm", critic_max_grad_norm)):
            if limit is not None and not (float(limit) > 0.0 and math.isfinite(float(limit))):
                raise ValueError(f"{name} must be a positive finite gradient norm or None (no clipping), got {limit!r}.")
        if (actor_max_grad_norm is not None or critic_max_grad_norm is not None) and not issubclass(
            optimizer_class, GradClipMixin
        ):
            raise ValueError(
                f"optimizer_class={optimizer_class!r} does not honour per-group 'max_grad_norm', so "
                "actor_max_grad_norm / critic_max_grad_norm would be ignored. Use "
                "rfc_gym.sb3.policy.LRScaledAdam, derive from GradClipMixin, or set both to None."
            )
        self.actor_max_grad_norm = None if actor_max_grad_norm is None else float(actor_max_grad_norm)
        self.critic_max_grad_norm = None if critic_max_grad_norm is None else float(critic_max_grad_norm)
        if compute_dtype not in COMPUTE_DTYPES:
            raise ValueError(f"compute_dtype must be one of {', '.join(COMPUTE_DTYPES)}, got {compute_dtype!r}.")
        self.compute_dtype = compute_dtype
        if value_lr_ratio is not None and value_lr is not None:
            raise ValueError(
                f"Give either value_lr_ratio ({value_lr_ratio}) or value_lr ({value_lr}), not both."
            )
        if value_lr is not None:
            actor_lr0 = float(lr_schedule(1.0))
            if not (actor_lr0 > 0.0 and math.isfinite(actor_lr0)):
                raise ValueError(
                    f"value_lr={value_lr} needs a positive initial learning_rate to take a ratio "
                    f"from, got learning_rate(1)={actor_lr0}; pass value_lr_ratio instead."
                )
            value_lr_ratio = float(value_lr) / actor_lr0
        if value_lr_ratio is None:
            value_lr_ratio = PAPER_VALUE_LR / PAPER_POLICY_LR
        if not (value_lr_ratio > 0.0 and math.isfinite(value_lr_ratio)):
            raise ValueError(f"value_lr_ratio must be a positive finite number, got {value_lr_ratio}.")
        # Set before super().__init__, which calls _build (where the optimizer is made).
        self.value_lr_ratio = float(value_lr_ratio)
        # (indices, coefficients) of a penalty on the action mean (set_mean_penalty); None: off.
        self._mean_penalty: tuple[th.Tensor, th.Tensor] | None = None
        # None: the squared form; a float: the magnitude form's smoothing (action units).
        self._mean_penalty_eps: float | None = None
        self._mean_penalty_log: list[float] = []

        if optimizer_kwargs is None:
            optimizer_kwargs = {"eps": SB3_ADAM_EPS} if issubclass(optimizer_class, th.optim.Adam) else {}
        if net_arch is None:
            net_arch = {key: list(sizes) for key, sizes in PAPER_NET_ARCH.items()}
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            log_std_init=log_std_init,
            share_features_extractor=share_features_extractor,
            use_sde=False,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            **kwargs,
        )

    # ------------------------------------------------------------------ construction
    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        assert isinstance(self.action_dist, DiagGaussianDistribution)  # Box + no gSDE
        # Fixed exploration noise: keep log_std as a (saved) parameter but never train it.
        with th.no_grad():
            self.log_std.fill_(self.log_std_init)
        self.log_std.requires_grad_(False)
        # Replace SB3's single-group optimizer with actor / critic groups.
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self._param_groups(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def _param_groups(self) -> list[dict[str, Any]]:
        """Actor and critic param groups (trainable parameters only), grouped by module."""
        actor_modules = [self.pi_features_extractor, self.mlp_extractor.policy_net, self.action_net]
        critic_modules = [self.vf_features_extractor, self.mlp_extractor.value_net, self.value_net]
        seen: set[int] = set()

        def collect(modules: list[nn.Module]) -> list[nn.Parameter]:
            # A shared features extractor (share_features_extractor=True) appears in both lists;
            # its parameters go to the first group that claims them, the actor's.
            params = []
            for module in modules:
                for p in module.parameters():
                    if p.requires_grad and id(p) not in seen:
                        seen.add(id(p))
                        params.append(p)
            return params

        actor = collect(actor_modules)
        critic = collect(critic_modules)
        stray = [n for n, p in self.named_parameters() if p.requires_grad and id(p) not in seen]
        if stray:
            raise RuntimeError(
                f"RFCPolicy cannot tell whether these parameters belong to the actor or the critic: "
                f"{stray}. Add them to RFCPolicy._param_groups."
            )
        return [
            {"params": actor, LR_SCALE_KEY: 1.0, MAX_GRAD_NORM_KEY: self.actor_max_grad_norm, "name": ACTOR_GROUP},
            {
                "params": critic, LR_SCALE_KEY: self.value_lr_ratio,
                MAX_GRAD_NORM_KEY: self.critic_max_grad_norm, "name": CRITIC_GROUP,
            },
        ]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        # The resolved ratio is saved (not value_lr), because a policy loaded on its own gets a
        # dummy schedule whose initial value is 0 and no ratio could be derived from it.
        data.update(
            value_lr_ratio=self.value_lr_ratio,
            share_features_extractor=self.share_features_extractor,
            compute_dtype=self.compute_dtype,
            actor_max_grad_norm=self.actor_max_grad_norm,
            critic_max_grad_norm=self.critic_max_grad_norm,
        )
        return data

    # ------------------------------------------------------------------ network evaluation
    def _heads(self, obs: th.Tensor, actor: bool = True, critic: bool = True) -> tuple[th.Tensor | None, th.Tensor | None]:
        """The action mean and the value of ``obs`` (float32; None for a head not asked for),
        evaluated in ``compute_dtype``. Every path (rollout, update, predict) comes here, so
        they all evaluate the same function."""
        lowp = self.compute_dtype != "float32"
        with th.autocast(self.device.type, dtype=COMPUTE_DTYPES[self.compute_dtype], enabled=lowp):
            if self.share_features_extractor:
                pi_features = vf_features = BaseModel.extract_features(self, obs, self.features_extractor)
            else:
                pi_features = BaseModel.extract_features(self, obs, self.pi_features_extractor) if actor else None
                vf_features = BaseModel.extract_features(self, obs, self.vf_features_extractor) if critic else None
            mean = self.action_net(self.mlp_extractor.forward_actor(pi_features)) if actor else None
            values = self.value_net(self.mlp_extractor.forward_critic(vf_features)) if critic else None
        if lowp:
            mean = mean.float() if mean is not None else None
            values = values.float() if values is not None else None
        return mean, values

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Actions, values and log-probabilities for a batch of observations (the rollout's call).

        The same Gaussian as SB3's ``DiagGaussianDistribution``, written out because the std is
        fixed and building a ``torch.distributions.Normal`` per call, with its argument
        validation, is a fifth of the call: 0.57 vs 0.69 ms per 50-observation batch on one
        thread (``benchmarks/policy_forward.py``). The log-density is Normal's own formula.
        """
        mean, values = self._heads(obs)
        log_std = self.log_std
        if deterministic:
            actions = mean
        else:
            actions = mean + th.randn_like(mean) * log_std.exp()
        log_prob = gaussian_log_prob(actions, mean, log_std)
        return actions.reshape((-1, *self.action_space.shape)), values, log_prob

    def evaluate_actions(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Values, log-probabilities of ``actions`` and entropies (the update's call), with the
        rollout's formula. The entropy of the fixed-std Gaussian is a constant per sample."""
        mean, values = self._heads(obs)
        if self._mean_penalty is not None and mean.requires_grad:
            self._add_mean_penalty_gradient(mean)
        log_std = self.log_std
        log_prob = gaussian_log_prob(actions, mean, log_std)
        entropy = (0.5 + _HALF_LOG_2PI + log_std).sum().expand(mean.shape[0])
        return values, log_prob, entropy

    # ------------------------------------------------------------------ penalty on the action mean
    def set_mean_penalty(self, indices: th.Tensor | None, coefficients: th.Tensor | None = None,
                         magnitude_eps: float | None = None) -> None:
        """Add a penalty on the action mean's dimensions ``indices`` to the loss of every PPO
        update from now on (None: remove it).

        Squared form (``magnitude_eps`` None): ``mean_b Σ_i c_i μ_{b,i}²``. Magnitude form (a
        float ε > 0): the indices are taken as consecutive 3-vectors g (a force or a torque) and
        the term is ``mean_b Σ_g c_g (√(‖μ_{b,g}‖² + ε²) − ε)``, the vectors' lengths smoothed
        within ε of zero, where ``c_g`` is the (shared) coefficient of the vector's three
        indices. The squared form costs a short large residual far more than a long small one
        of the same mean length; the magnitude form costs them the same.

        SB3's ``PPO.train`` has no place for an extra loss term, so the term enters as its
        gradient: :meth:`evaluate_actions` (PPO's only call in the update) adds the term's
        gradient with respect to the mean of each of its B samples (``2 c_i μ_{b,i} / B`` in the
        squared form) to the gradient that reaches it, which is exactly what adding the term to
        the mini-batch's loss would do. The term is not part of the saved policy;
        :mod:`rfc_gym.sb3.schedules` and :mod:`rfc_gym.sb3.residual_budget` set it.

        :param indices: action dimensions (1-D integer tensor).
        :param coefficients: one non-negative weight per index (loss units per action unit², or
            per action unit in the magnitude form).
        :param magnitude_eps: ε of the magnitude form (action units, > 0); None: squared form.
        """
        if indices is None:
            self._mean_penalty = None
            self._mean_penalty_eps = None
            return
        idx = th.as_tensor(indices, dtype=th.long, device=self.device).reshape(-1)
        coef = th.as_tensor(coefficients, dtype=th.float32, device=self.device).reshape(-1)
        if coef.shape != idx.shape:
            raise ValueError(f"set_mean_penalty: {coef.numel()} coefficients for {idx.numel()} indices.")
        if not bool(th.all(th.isfinite(coef) & (coef >= 0))):
            raise ValueError(f"set_mean_penalty: coefficients must be finite and >= 0, got {coef.tolist()}.")
        if magnitude_eps is not None:
            if not (math.isfinite(magnitude_eps) and magnitude_eps > 0):
                raise ValueError(f"set_mean_penalty: magnitude_eps must be a finite length > 0, got {magnitude_eps!r}.")
            if idx.numel() % 3 or not bool(th.all(coef.reshape(-1, 3) == coef.reshape(-1, 3)[:, :1])):
                raise ValueError(
                    "set_mean_penalty: the magnitude form takes 3-vectors, so it needs a multiple of 3 "
                    f"indices with one coefficient per vector; got {idx.numel()} indices, coefficients "
                    f"{coef.tolist()}."
                )
            magnitude_eps = float(magnitude_eps)
        self._mean_penalty = (idx, coef)
        self._mean_penalty_eps = magnitude_eps

    def pop_mean_penalty_stats(self) -> list[float]:
        """The penalty term's value on each mini-batch since the last call (loss units)."""
        values, self._mean_penalty_log = self._mean_penalty_log, []
        return values

    def _add_mean_penalty_gradient(self, mean: th.Tensor) -> None:
        idx, coef = self._mean_penalty  # type: ignore[misc]
        eps = self._mean_penalty_eps
        picked = mean.detach()[:, idx]
        if eps is None:
            term = (coef * picked * picked).sum(dim=-1)
            grad = 2.0 * coef * picked
        else:
            vectors = picked.reshape(picked.shape[0], -1, 3)
            per_vector = coef.reshape(-1, 3)[:, 0]
            length = th.sqrt((vectors * vectors).sum(dim=-1) + eps * eps)
            term = (per_vector * (length - eps)).sum(dim=-1)
            grad = (per_vector[:, None] * vectors / length[..., None]).reshape(picked.shape)
        self._mean_penalty_log.append(float(term.mean()))
        extra = th.zeros_like(mean)
        extra[:, idx] = grad / mean.shape[0]

        def add(grad: th.Tensor) -> th.Tensor:
            return grad + extra

        mean.register_hook(add)

    def get_distribution(self, obs: th.Tensor) -> Distribution:
        """The action distribution of ``obs`` (SB3's ``predict`` samples it or takes its mode)."""
        mean, _ = self._heads(obs, critic=False)
        return self.action_dist.proba_distribution(mean, self.log_std)

    def predict_values(self, obs: th.Tensor) -> th.Tensor:
        _, values = self._heads(obs, actor=False)
        return values

    # ------------------------------------------------------------------ introspection
    @property
    def action_std(self) -> float:
        """The fixed action standard deviation, mean over action dimensions (normalised action
        units; per dimension: ``log_std.exp()``, which :class:`~rfc_gym.sb3.schedules.ResidualStdSchedule`
        sets on the residual's wrench)."""
        return float(th.exp(self.log_std.detach()).mean())

    def actor_parameters(self) -> list[nn.Parameter]:
        """Parameters trained at the actor learning rate."""
        return list(self._group(ACTOR_GROUP)["params"])

    def _group(self, name: str) -> dict[str, Any]:
        for group in self.optimizer.param_groups:
            if group.get("name") == name:
                return group
        raise KeyError(f"no optimizer param group named {name!r}")
