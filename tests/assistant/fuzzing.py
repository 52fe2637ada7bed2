"""Seeded random JSON values for the fuzz tests of the app's routes: every JSON type, nested, with the edge
values that once gave a 5xx (huge integers, NUL characters, long strings)."""

import random

STRINGS = ["", "0", "plate", "\u0000", "x" * 300, "x" * 3000, "[[[", '{"a":', "P-1"]


def random_json(rng: random.Random, names: list[str], depth: int = 0, max_depth: int = 4):
    """A random JSON value; objects take their keys from ``names`` (the route's fields and a stranger)."""
    kinds = ["int", "big", "float", "str", "bool", "null"] + (["list", "dict"] if depth < max_depth else [])
    kind = rng.choice(kinds)
    if kind == "int":
        return rng.randint(-10, 20)
    if kind == "big":
        return rng.choice([2**63, -(2**63) - 1, 10**30, 2**64])
    if kind == "float":
        return rng.choice([0.5, -1.0, 1e308, 3.0])
    if kind == "str":
        return rng.choice(STRINGS)
    if kind == "bool":
        return rng.choice([True, False])
    if kind == "null":
        return None
    if kind == "list":
        return [random_json(rng, names, depth + 1, max_depth) for _ in range(rng.randint(0, 3))]
    return {rng.choice(names): random_json(rng, names, depth + 1, max_depth) for _ in range(rng.randint(0, 3))}
