"""RL Zoo's ``best_model.zip`` with the observation statistics of its own moment.

RL Zoo's ExperimentManager appends an :class:`~stable_baselines3.common.callbacks.EvalCallback`
after the YAML's callbacks. At each new best it saves ``best_model.zip`` and, through its
``callback_on_new_best`` (``rl_zoo3.callbacks.SaveVecNormalizeCallback``), ``ENV_ID/vecnormalize.pkl``;
at the end of training ``save_trained_model`` overwrites that file with the final statistics, so
the best model's own are lost. :class:`ZooBestModelStatistics`, listed under the YAML entry's
``callback:``, keeps a copy: ``best_model_vecnormalize.pkl`` beside ``best_model.zip``, which
:func:`rfc_gym.sb3.loading.load_policy` pairs with it.

Timing: within one env step the YAML's callbacks run before the EvalCallback, so a best saved at
step t is seen at step t + 1 (one at the last step: when training ends, before
``save_trained_model``). Until then nothing else writes ``vecnormalize.pkl``, so the file still
holds the statistics of the best's moment; the live ones have counted one more step. The copy is
checked to be of the best model's moment (:func:`~rfc_gym.sb3.loading.check_same_moment`) and
written atomically.
"""

from __future__ import annotations

import logging
import pickle
import sys
import warnings
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback, EventCallback

from rfc_gym._atomic import atomic_write_bytes
from rfc_gym.sb3.loading import ZOO_BEST_STATS, check_same_moment, model_num_timesteps

__all__ = ["ZooBestModelStatistics", "zoo_eval_callback"]

_LOG = logging.getLogger(__name__)
#: The file RL Zoo's SaveVecNormalizeCallback writes (without a ``name_prefix``) into its save_path.
_ZOO_STATS = "vecnormalize.pkl"


def zoo_eval_callback(callback: BaseCallback | None) -> EvalCallback | None:
    """RL Zoo's EvalCallback in the callback tree ``callback`` (members of CallbackLists, children of
    EventCallbacks): the one that saves ``best_model.zip`` and, on a new best, the statistics
    (``SaveVecNormalizeCallback`` without a name prefix); None if the tree has none."""
    # An RL Zoo callback exists only where its module is loaded; elsewhere (rfc-gym train) nothing
    # needs importing rl_zoo3.
    zoo = sys.modules.get("rl_zoo3.callbacks")
    if zoo is None:
        return None
    stack = [callback]
    while stack:
        cb = stack.pop()
        if (isinstance(cb, EvalCallback) and cb.best_model_save_path is not None
                and isinstance(cb.callback_on_new_best, zoo.SaveVecNormalizeCallback)
                and cb.callback_on_new_best.name_prefix is None):
            return cb
        if isinstance(cb, CallbackList):
            stack.extend(reversed(cb.callbacks))
        elif isinstance(cb, EventCallback):
            stack.append(cb.callback)
    return None


class ZooBestModelStatistics(BaseCallback):
    """Writes ``best_model_vecnormalize.pkl`` beside RL Zoo's ``best_model.zip`` after each new best
    (module docstring). Without RL Zoo's EvalCallback among the training's callbacks
    (``rfc-gym train``, or RL Zoo with ``--eval-freq -1``) it does nothing.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self._eval: EvalCallback | None = None
        self._searched = False
        # The EvalCallback's best_mean_reward before its first evaluation: any evaluation is a new best.
        self._copied_best = float("-inf")

    def _on_step(self) -> bool:
        if not self._searched:
            self._searched = True
            # The CallbackList that collect_rollouts calls (SB3 puts its locals here before each step).
            self._eval = zoo_eval_callback(self.locals.get("callback"))
            if self._eval is None:
                _LOG.debug("no RL Zoo EvalCallback among the callbacks: %s is not written", ZOO_BEST_STATS)
        self._copy_new_best()
        return True

    def _on_training_end(self) -> None:
        self._copy_new_best()  # a new best at the last step has had no next step

    def _copy_new_best(self) -> None:
        """Copy ``ENV_ID/vecnormalize.pkl`` beside ``best_model.zip`` if the EvalCallback has found a
        new best since the last copy (RL Zoo may call ``on_training_end`` a second time)."""
        ev = self._eval
        if ev is None or ev.best_mean_reward == self._copied_best:
            return
        self._copied_best = ev.best_mean_reward
        source = Path(ev.callback_on_new_best.save_path) / _ZOO_STATS
        if not source.is_file():
            return  # trained without VecNormalize: the best model needs no statistics
        best = Path(ev.best_model_save_path) / "best_model.zip"
        dest = best.parent / ZOO_BEST_STATS
        try:
            data = source.read_bytes()  # read once: what is checked is what is written
            stats = pickle.loads(data)  # noqa: S301 - RL Zoo's own statistics pickle
            check_same_moment(best, model_num_timesteps(best), source, stats)
            atomic_write_bytes(dest, data)
        except Exception as exc:  # noqa: BLE001 - a missing copy must not end a long training run
            warnings.warn(f"rfc_gym: {dest} not written ({type(exc).__name__}: {exc}).", RuntimeWarning, stacklevel=2)
            return
        if self.verbose >= 1:
            print(f"Saving the best model's VecNormalize statistics to {dest}")
