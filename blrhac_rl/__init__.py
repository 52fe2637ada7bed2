"""blrhac-rl: BLR-HAC on TorchRL — assistive agents that learn a person's preferences while working with them."""

from ._version import __version__
from .envs import SurfaceRearrangementEnv, make_env
from .population import Population, make_population
from .presets import Preset, PresetError, available_presets, load_preset


__all__ = [
    "__version__",
    "Population",
    "Preset",
    "PresetError",
    "SurfaceRearrangementEnv",
    "available_presets",
    "load_preset",
    "make_env",
    "make_population",
]
