"""Presets whose locations hold several objects, shared by the tests of every layer that sees capacities."""

import numpy as np

from blrhac_rl.presets import load_preset

#: 3 shelves of 2 places each, 5 objects of 4 types per episode: more objects than locations, one place left.
SHELVES = load_preset("small").replace(name="shelves", num_objects=4, num_locations=3, capacity=2, num_instances=5)
#: capacities that differ by location, every place filled (N = 9 places over L = 5 locations)
MIXED = load_preset("small").replace(name="small_mixed", capacity=[2, 1, 3, 1, 2])

CAPACITY_PRESETS = [SHELVES, MIXED]
CAPACITY_IDS = ["shelves", "small_mixed"]

#: the YAML of SHELVES with small splits: a preset file for the recipes' smoke runs (``env=<path>``)
SHELVES_YAML = """\
name: shelves
num_objects: 4
num_locations: 3
capacity: 2
num_instances: 5
replacement: true
object_names: [cup, plate, bowl, jar]
location_names: [top, middle, bottom]
population: {num_modes: 3, sigma: 0.25, train: 40, eval: 8, test: 8, test_far: 8}
person: {pick: greedy, temperature: 0.0}
"""


def cells(preset, location: int) -> slice:
    """The rack cells of ``location`` (location-major, presets.Places)."""
    capacity = np.array(preset.capacities)
    start = int(capacity[:location].sum())
    return slice(start, start + int(capacity[location]))
