"""The surface-rearrangement environments: batched TorchRL and the single-episode Gymnasium reference."""

from .gym_env import SurfaceRearrangementGymEnv, register_envs
from .torchrl_env import SurfaceRearrangementEnv, make_env

register_envs()

__all__ = ["SurfaceRearrangementEnv", "SurfaceRearrangementGymEnv", "make_env", "register_envs"]
