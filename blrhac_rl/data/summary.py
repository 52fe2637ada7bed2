"""A human-readable summary of a dataset directory: what was made, how big, from what."""

from __future__ import annotations

from ..presets import SPLITS
from .dataset import Dataset


def _size_on_disk(dataset: Dataset) -> int:
    return sum(f.stat().st_size for f in dataset.path.rglob("*") if f.is_file())


def dataset_summary(dataset: Dataset) -> str:
    m, p = dataset.manifest, dataset.preset
    places = "" if p.places.single else f" ({p.num_places} places, capacity {p.capacity if isinstance(p.capacity, int) else list(p.capacity)})"
    lines = [
        f"dataset {dataset.path}",
        f"  preset {p.name}: {p.num_objects} objects x {p.num_locations} locations{places}, N = {p.horizon} per episode",
        f"  scale {m['scale']}, seed {m['seed']}, {_size_on_disk(dataset) / 2**20:.1f} MiB on disk",
        "  split      people  episodes  transitions",
    ]
    for split in SPLITS:
        c = m["counts"][split]
        lines.append(f"  {split:<9} {c['preferences']:>7} {c['episodes']:>9} {c['transitions']:>12,}")
    return "\n".join(lines)
