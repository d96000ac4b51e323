"""Gymnasium wrappers for the RFC envs. Imported lazily: the CVAE wrapper needs torch and the
recorder needs rerun, and neither should load just because the regulariser is used."""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ResidualRegularizer": "rfc_gym.wrappers.residual_regularizer",
    "explicit_regularizer": "rfc_gym.wrappers.residual_regularizer",
    "implicit_regularizer": "rfc_gym.wrappers.residual_regularizer",
    "residual_regularizer_from_action": "rfc_gym.wrappers.residual_regularizer",
    "KinematicPolicyTargets": "rfc_gym.wrappers.kinematic_targets",
    "RerunRecorder": "rfc_gym.wrappers.rerun_recorder",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'rfc_gym.wrappers' has no attribute {name!r}")
