"""Demonstration datasets: generation (Alg. 2), memory-mapped storage, loading and history windows."""

from .dataset import Dataset, DatasetError, SplitData, history_windows, load_dataset
from .generate import SCALES, DatasetScale, SplitScale, generate_dataset

__all__ = [
    "SCALES",
    "Dataset",
    "DatasetError",
    "DatasetScale",
    "SplitData",
    "SplitScale",
    "generate_dataset",
    "history_windows",
    "load_dataset",
]
