"""rfc_gym: Residual Force Control (Yuan & Kitani, NeurIPS 2020) for Gymnasium and Stable-Baselines3.

Importing the package registers the environment ids (``import rfc_gym`` or
``gym.make("rfc_gym:RFCHumanoid-Explicit-v0")``); nothing heavy is imported here.
"""

import importlib

import gymnasium as gym

__version__ = "0.1.0"

ENV_IDS = {
    "RFCHumanoid-Implicit-v0": "implicit",
    "RFCHumanoid-Explicit-v0": "explicit",
    "RFCHumanoid-NoResidual-v0": "none",
}

# Extended motion synthesis: the same envs wrapped in the CVAE kinematic policy's targets
# (rfc_gym.wrappers.KinematicPolicyTargets); they need ``cvae_model=<dir or checkpoint>``.
SYNTHESIS_ENV_IDS = {
    "RFCHumanoidSynthesis-Implicit-v0": "implicit",
    "RFCHumanoidSynthesis-Explicit-v0": "explicit",
    "RFCHumanoidSynthesis-NoResidual-v0": "none",
}

for _id, _mode in ENV_IDS.items():
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point="rfc_gym.envs.humanoid_env:RFCHumanoidEnv",
            vector_entry_point="rfc_gym.envs.vector:RFCHumanoidVectorEnv",
            kwargs={"residual": _mode},
        )
for _id, _mode in SYNTHESIS_ENV_IDS.items():
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point="rfc_gym.wrappers.kinematic_targets:make_synthesis_env",
            kwargs={"residual": _mode},
        )


def __getattr__(name: str):
    # `rfc_gym.wrappers` without an explicit import, and without importing it eagerly.
    if name in ("wrappers", "envs", "mocap", "sb3", "kinematic", "viz", "metrics", "models"):
        return importlib.import_module(f"rfc_gym.{name}")
    raise AttributeError(f"module 'rfc_gym' has no attribute {name!r}")
