"""RL Zoo hyperparameter search (``-optimize``) that keeps RFCPolicy's network.

RL Zoo's PPO sampler (``rl_zoo3.hyperparams_opt.sample_ppo_params``) also samples the network:
``net_arch`` ("tiny" (64, 64), "small", "medium") and ``activation_fn`` (tanh / relu), returned as a
new ``policy_kwargs`` that *replaces* the YAML's, so every trial trains some other network than
the paper's (512, 256) ReLU actor / critic, and loses ``value_lr_ratio`` (the critic's 6× learning
rate). RL Zoo has no option to turn that off; importing this module (``--gym-packages`` imports
any module) swaps the ``ppo`` entry of RL Zoo's sampler table for :func:`sample_rfc_ppo_params`,
which samples everything RL Zoo samples except the network, so the YAML's ``policy`` and
``policy_kwargs`` stay::

    python -m rl_zoo3.train --algo ppo --env RFCHumanoid-Implicit-v0 \\
        --gym-packages rfc_gym rfc_gym.sb3.zoo_sampler -conf zoo_configs/ppo.yml \\
        --env-kwargs clip:"'cartwheel'" -optimize --n-trials 20 --n-jobs 1 -n 2000000

Without ``rfc_gym.sb3.zoo_sampler`` the search samples its own network sizes.
"""

from __future__ import annotations

from typing import Any

__all__ = ["NETWORK_KEYS", "sample_rfc_ppo_params", "install"]

#: Sampled keys that describe the network (dropped: RFCPolicy's come from the YAML).
NETWORK_KEYS = ("net_arch", "activation_fn", "ortho_init")


def sample_rfc_ppo_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """RL Zoo's PPO sample without ``policy_kwargs`` (the network): the YAML's policy_kwargs stay."""
    from rl_zoo3.hyperparams_opt import sample_ppo_params

    params = sample_ppo_params(trial, n_actions, n_envs, additional_args)
    params.pop("policy_kwargs", None)
    for key in NETWORK_KEYS:
        params.pop(key, None)
    return params


def install() -> None:
    """Make RL Zoo's ``-optimize`` use :func:`sample_rfc_ppo_params` for ``--algo ppo``."""
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER

    HYPERPARAMS_SAMPLER["ppo"] = sample_rfc_ppo_params


try:  # importing the module is how RL Zoo's --gym-packages reaches it
    install()
except ImportError:  # rl_zoo3 not installed: nothing to patch
    pass
