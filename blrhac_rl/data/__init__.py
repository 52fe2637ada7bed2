"""Demonstration datasets: generation (Alg. 2), memory-mapped storage, loading, history windows and the
pretraining replay buffer."""

from .dataset import Dataset, DatasetError, SplitData, history_windows, load_dataset
from .generate import SCALES, DatasetScale, SplitScale, generate_dataset
from .sampler import WindowSampler, WindowStorage, make_replay_buffer

__all__ = [
    "SCALES",
    "Dataset",
    "DatasetError",
    "DatasetScale",
    "SplitData",
    "SplitScale",
    "WindowSampler",
    "WindowStorage",
    "generate_dataset",
    "history_windows",
    "load_dataset",
    "make_replay_buffer",
]
