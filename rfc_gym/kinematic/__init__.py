"""CVAE kinematic policy of RFC's extended motion synthesis.

* :mod:`~rfc_gym.kinematic.state`: heading-invariant per-frame state (NumPy only);
* :mod:`~rfc_gym.kinematic.model`: the CVAE (torch);
* :mod:`~rfc_gym.kinematic.dataset`: training windows from reference clips;
* :mod:`~rfc_gym.kinematic.train`: training, checkpoints, :func:`load_cvae`.

Names are imported lazily so that ``rfc_gym.kinematic.state`` does not pull in torch.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "state_structure": "state", "state_dim": "state", "qpos_qvel_to_states": "state",
    "states_to_qpos": "state", "states_to_qvel": "state", "continuation_to_qpos": "state",
    "CVAE": "model", "CVAEConfig": "model", "cvae_loss": "model",
    "StateSequence": "dataset", "WindowSampler": "dataset", "clip_state_sequences": "dataset",
    "split_heldout": "dataset", "DEFAULT_CLIPS": "dataset",
    "train_cvae": "train", "load_cvae": "train", "CheckpointError": "train", "TrainResult": "train",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"rfc_gym.kinematic.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'rfc_gym.kinematic' has no attribute {name!r}")
