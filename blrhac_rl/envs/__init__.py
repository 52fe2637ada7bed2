"""The surface-rearrangement environments: batched TorchRL and the single-episode Gymnasium reference."""

from .torchrl_env import SurfaceRearrangementEnv, make_env

__all__ = ["SurfaceRearrangementEnv", "make_env"]
