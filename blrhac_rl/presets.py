"""Environment presets: one YAML file per household, validated into a typed config.

Every knob of the task and of the simulated person lives in the preset, so a study is a file, not a code edit.
Presets ship inside the package (``blrhac_rl/_presets`` in a wheel, ``envs/`` in a source checkout); any other
YAML path can be passed too.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy
import torch
import yaml

from . import checks
from .errors import ConfigError

#: Largest number of object types / locations. Object and location codes are stored as ``uint8`` on disk
#: (rack cells hold ``object + 1``, 0 = empty), which keeps a paper-scale ``large`` dataset near 1 GB; and a
#: batch of B people holds B x O x L floats of hidden preference, which stays small below this bound.
MAX_OBJECTS = 250
MAX_LOCATIONS = 250
#: Largest number of places (the locations' capacities summed): the rack has one cell per place, and an episode
#: places at most that many objects, so step indices and remaining counts stay ``uint8`` on disk too.
MAX_PLACES = 250
#: Largest number of mode centres and of people in one split: each is an (O, L) float32 matrix drawn at once,
#: so beyond these a typo would exhaust memory rather than describe a population.
MAX_MODES = 1000
MAX_PEOPLE = 1_000_000

SPLITS = ("train", "eval", "test", "test_far")
#: Smallest positive person.temperature: below it theta / temperature overflows float32 (and the person is an
#: argmax person in all but name).
MIN_TEMPERATURE = 1e-6
PICKS = ("greedy", "uniform")


class PresetError(ConfigError):
    """A preset file or field is invalid; the message names the field and what was expected."""


@dataclass(frozen=True)
class PopulationConfig:
    """How the simulated preference population is drawn (paper Sec. "Modeling a Diverse User Population")."""

    num_modes: int = 5  #: M mode centres; the one farthest from the others is held out as the far mode
    sigma: float = 0.25  #: standard deviation of an individual around its mode centre
    train: int = 1000  #: preferences in the train split (spread evenly over the near modes)
    eval: int = 100  #: preferences in the eval split (near modes)
    test: int = 100  #: preferences in the test split (near modes)
    test_far: int = 100  #: preferences in the test_far split (far mode)

    def split_size(self, split: str) -> int:
        if split not in SPLITS:
            raise PresetError(f"split: expected one of {list(SPLITS)}, got {split!r}")
        return getattr(self, split)


@dataclass(frozen=True)
class PersonConfig:
    """How the simulated person picks objects and where they want them."""

    pick: str = "greedy"  #: greedy = best remaining (instance, vacant location) pair; uniform = random instance
    temperature: float = 0.0  #: 0 = argmax person; > 0 = Boltzmann-rational person who samples instead


class Places:
    """The places of a preset's locations: location l holds ``capacity[l]`` objects.

    The rack (the ``rack`` observation, the datasets, the model input) has one cell per place, S = sum of the
    capacities, location-major: location l owns the ``capacity[l]`` consecutive cells from ``offset[l]``, filled
    in the order objects arrive there (0 = a free place, o + 1 = type o). With capacity 1 everywhere (every
    paper preset) cell l is location l, as before capacities existed. A location is vacant (``action_mask``)
    while it has a free place; ``free`` counts them.
    """

    def __init__(self, capacity: Sequence[int]):
        self.capacity = tuple(int(c) for c in capacity)
        self.num_locations = len(self.capacity)
        self.size = sum(self.capacity)  #: S, the number of places (rack cells)
        self.single = all(c == 1 for c in self.capacity)  #: one place per location: cell l is location l
        counts = torch.tensor(self.capacity, dtype=torch.int64)
        self.capacity_tensor = counts  #: (L,) int64
        self.location = torch.repeat_interleave(torch.arange(self.num_locations), counts)  #: (S,) each cell's location
        self.offset = counts.cumsum(0) - counts  #: (L,) each location's first cell
        self._on: dict[torch.device, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    def __repr__(self) -> str:
        return f"Places(capacity={list(self.capacity)})"

    def __eq__(self, other) -> bool:
        return isinstance(other, Places) and other.capacity == self.capacity

    def __hash__(self) -> int:
        return hash(self.capacity)

    def on(self, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(capacity (L,), location (S,), offset (L,)) on ``device``, moved once per device."""
        device = torch.device(device)
        if device not in self._on:
            self._on[device] = tuple(t.to(device) for t in (self.capacity_tensor, self.location, self.offset))
        return self._on[device]

    def free(self, rack: torch.Tensor) -> torch.Tensor:
        """Free places per location (..., L) int64 of racks (..., S)."""
        empty = (rack == 0).long()
        if self.single:
            return empty
        _, location, _ = self.on(rack.device)
        return empty.new_zeros((*rack.shape[:-1], self.num_locations)).index_add_(-1, location, empty)

    def vacant(self, rack: torch.Tensor) -> torch.Tensor:
        """The vacancy mask (..., L) bool of racks (..., S): the locations with a free place."""
        return rack == 0 if self.single else self.free(rack) > 0

    def cell(self, location: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
        """The rack cell the next object placed at ``location`` fills, given that location's ``free`` places."""
        if self.single:
            return location
        capacity, _, offset = self.on(location.device)
        return offset[location] + capacity[location] - free


@functools.lru_cache(maxsize=None)
def places_of(capacity: tuple[int, ...]) -> Places:
    """The (shared, read-only) :class:`Places` of a capacity tuple."""
    return Places(capacity)


@dataclass(frozen=True)
class Preset:
    """A surface-rearrangement household: O object types, L locations of given capacities, N instances per episode."""

    name: str  #: preset name (file stem for shipped presets)
    num_objects: int  #: O, number of object types
    num_locations: int  #: L, number of locations
    num_instances: int | None = None  #: N, instances per episode; None means N = the number of places (L with capacity 1)
    replacement: bool = True  #: draw instances from the O types with replacement (False needs O >= N)
    object_names: tuple[str, ...] | None = None  #: optional human-readable object names (length O)
    location_names: tuple[str, ...] | None = None  #: optional human-readable location names (length L)
    location_positions: tuple[tuple[int, int], ...] | None = None  #: optional (row, column) of each location on the page; display only, not part of the preset's identity (to_dict)
    population: PopulationConfig = field(default_factory=PopulationConfig)  #: population knobs
    person: PersonConfig = field(default_factory=PersonConfig)  #: simulated-person knobs
    capacity: int | tuple[int, ...] = 1  #: objects each location holds: one number for all, or one per location (a tuple only where they differ)

    @property
    def capacities(self) -> tuple[int, ...]:
        """The capacity of every location (L,)."""
        c = self.capacity
        return (c,) * self.num_locations if isinstance(c, int) else c

    @property
    def places(self) -> Places:
        """The locations' places: the rack's layout and the vacancy rule (:class:`Places`)."""
        return places_of(self.capacities)

    @property
    def num_places(self) -> int:
        """S, the number of places (rack cells): the capacities summed, L with capacity 1."""
        return sum(self.capacities)

    @property
    def horizon(self) -> int:
        """N, the number of placements in one episode."""
        return self.num_places if self.num_instances is None else self.num_instances

    def to_dict(self) -> dict[str, Any]:
        """What makes two presets the same (datasets, checkpoints and session databases record it): every
        field but the display-only ``location_positions``, and ``capacity`` only where it is not 1, so a preset
        without capacities records what it did before they existed."""
        data = dataclasses.asdict(self)
        del data["location_positions"]
        if self.capacity == 1:
            del data["capacity"]
        elif isinstance(self.capacity, tuple):
            data["capacity"] = list(self.capacity)
        return data

    def replace(self, **changes: Any) -> "Preset":
        """A validated copy with some fields changed (nested: ``population={"sigma": 0.5}``)."""
        data = {**self.to_dict(), "location_positions": self.location_positions}
        for key, value in changes.items():
            if key in ("population", "person") and isinstance(value, Mapping):
                data[key] = {**data[key], **value}
            else:
                data[key] = value
        return preset_from_dict(data, source=f"preset {self.name!r} with overrides")


def _check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise PresetError(f"{name}: expected an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise PresetError(f"{name}: expected an integer {bound}, got {value}")
    return value


def _check_float(name: str, value: Any) -> float:
    """A finite number >= 0 that stays finite in float32 (theta and the person's temperature are float32)."""
    try:
        value = checks.number(value, name, low=0)
    except ConfigError as err:
        raise PresetError(str(err)) from None
    if value > float(numpy.finfo(numpy.float32).max) / 16:
        raise PresetError(f"{name}: expected a number small enough to stay finite in float32, got {value!r}")
    return value


def _check_names(name: str, value: Any, length: int) -> tuple[str, ...] | None:
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise PresetError(f"{name}: expected a list of {length} strings, got {value!r}")
    if len(value) != length:
        raise PresetError(f"{name}: expected {length} names, got {len(value)}")
    if len(set(value)) != len(value):
        raise PresetError(f"{name}: names must be unique, got {list(value)}")
    return tuple(value)


def _check_positions(name: str, value: Any, length: int) -> tuple[tuple[int, int], ...] | None:
    if value is None:
        return None
    ok = isinstance(value, (list, tuple)) and all(
        isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 100 for x in v)
        for v in value
    )
    if not ok:
        raise PresetError(f"{name}: expected a list of {length} [row, column] pairs of integers in [0, 100), got {value!r}")
    if len(value) != length:
        raise PresetError(f"{name}: expected {length} positions, got {len(value)}")
    positions = tuple((int(r), int(c)) for r, c in value)
    if len(set(positions)) != len(positions):
        raise PresetError(f"{name}: two locations share a position in {[list(p) for p in positions]}")
    return positions


def _check_capacity(name: str, value: Any, num_locations: int) -> int | tuple[int, ...]:
    """One capacity for every location, or one per location; a list of equal values becomes that number."""
    if isinstance(value, (list, tuple)):
        if len(value) != num_locations:
            raise PresetError(f"{name}: expected one capacity per location ({num_locations}), got {len(value)}")
        values = tuple(_check_int(f"{name}[{i}]", v, 1, MAX_PLACES) for i, v in enumerate(value))
        return values[0] if len(set(values)) == 1 else values
    if isinstance(value, bool) or not isinstance(value, int):
        raise PresetError(
            f"{name}: expected a positive integer or a list of {num_locations} positive integers, got {value!r}"
        )
    return _check_int(name, value, 1, MAX_PLACES)


def preset_from_dict(data: Mapping[str, Any], source: str = "preset") -> Preset:
    """Validate a raw mapping into a :class:`Preset`; every error names the field and ``source``."""
    if not isinstance(data, Mapping):
        raise PresetError(f"{source}: expected a mapping of preset fields, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(Preset)}
    unknown = set(data) - known
    if unknown:
        raise PresetError(f"{source}: unknown field(s) {sorted(unknown)}; expected some of {sorted(known)}")
    try:
        name = data["name"]
        num_objects = data["num_objects"]
        num_locations = data["num_locations"]
    except KeyError as err:
        raise PresetError(f"{source}: missing required field {err.args[0]!r}") from None
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", name):
        raise PresetError(
            f"{source}: name: expected a non-empty name of letters, digits, '_', '.', '-' (it names folders), "
            f"got {name!r}"
        )
    o = _check_int(f"{source}: num_objects", num_objects, 1, MAX_OBJECTS)
    l = _check_int(f"{source}: num_locations", num_locations, 1, MAX_LOCATIONS)
    capacity = _check_capacity(f"{source}: capacity", 1 if data.get("capacity") is None else data["capacity"], l)
    places = capacity * l if isinstance(capacity, int) else sum(capacity)
    if places > MAX_PLACES:
        raise PresetError(f"{source}: capacity: expected at most {MAX_PLACES} places in all, got {places}")
    n = data.get("num_instances")
    if n is not None:
        n = _check_int(f"{source}: num_instances", n, 1)
        if n > places:
            bound = f"num_locations ({l})" if capacity == 1 else f"the number of places ({places}, the capacities summed)"
            raise PresetError(f"{source}: num_instances: expected N <= {bound}, got N = {n}")
    horizon = places if n is None else n
    replacement = data.get("replacement", True)
    if not isinstance(replacement, bool):
        raise PresetError(f"{source}: replacement: expected true or false, got {replacement!r}")
    if not replacement and o < horizon:
        raise PresetError(
            f"{source}: replacement: false needs num_objects >= N, got O = {o} < N = {horizon}"
        )

    pop_raw = {} if data.get("population") is None else data["population"]
    if not isinstance(pop_raw, Mapping):
        raise PresetError(f"{source}: population: expected a mapping of fields, got {pop_raw!r}")
    pop_raw = dict(pop_raw)
    pop_known = {f.name for f in dataclasses.fields(PopulationConfig)}
    if set(pop_raw) - pop_known:
        raise PresetError(f"{source}: population: unknown field(s) {sorted(set(pop_raw) - pop_known)}")
    pop = PopulationConfig(**pop_raw)
    _check_int(f"{source}: population.num_modes", pop.num_modes, 2, MAX_MODES)
    for split in SPLITS:
        _check_int(f"{source}: population.{split}", getattr(pop, split), 1, MAX_PEOPLE)
    pop = dataclasses.replace(pop, sigma=_check_float(f"{source}: population.sigma", pop.sigma))

    person_raw = {} if data.get("person") is None else data["person"]
    if not isinstance(person_raw, Mapping):
        raise PresetError(f"{source}: person: expected a mapping of fields, got {person_raw!r}")
    person_raw = dict(person_raw)
    person_known = {f.name for f in dataclasses.fields(PersonConfig)}
    if set(person_raw) - person_known:
        raise PresetError(f"{source}: person: unknown field(s) {sorted(set(person_raw) - person_known)}")
    person = PersonConfig(**person_raw)
    if not isinstance(person.pick, str) or person.pick not in PICKS:
        raise PresetError(f"{source}: person.pick: expected one of {list(PICKS)}, got {person.pick!r}")
    t = _check_float(f"{source}: person.temperature", person.temperature)
    if 0 < t < MIN_TEMPERATURE:
        raise PresetError(
            f"{source}: person.temperature: expected 0 (argmax person) or a number >= {MIN_TEMPERATURE}, got {t!r}"
        )
    person = dataclasses.replace(person, temperature=t)

    return Preset(
        name=name,
        num_objects=o,
        num_locations=l,
        num_instances=n,
        replacement=replacement,
        object_names=_check_names(f"{source}: object_names", data.get("object_names"), o),
        location_names=_check_names(f"{source}: location_names", data.get("location_names"), l),
        location_positions=_check_positions(f"{source}: location_positions", data.get("location_positions"), l),
        population=pop,
        person=person,
        capacity=capacity,
    )


def _preset_dirs() -> list[Path]:
    """Where shipped presets live: ``blrhac_rl/_presets`` in an installed wheel (pyproject maps ``envs/``
    there), else the source checkout's ``envs/`` (an editable install or a plain checkout)."""
    here = Path(__file__).resolve().parent
    return [d for d in (here / "_presets", here.parent / "envs") if d.is_dir()]


def available_presets() -> list[str]:
    """Names of the shipped presets."""
    names = set()
    for d in _preset_dirs():
        names.update(p.stem for p in d.glob("*.yaml"))
    return sorted(names)


def load_preset(preset: str | Path | Preset | Mapping[str, Any]) -> Preset:
    """Load a preset by shipped name (``"small"``), by YAML path, or validate a mapping."""
    if isinstance(preset, Preset):
        return preset
    if isinstance(preset, Mapping):
        return preset_from_dict(preset)
    text = str(preset)
    path = Path(text)
    if text.endswith((".yaml", ".yml")) or path.is_file():
        if not path.is_file():
            raise PresetError(f"preset file {text!r} does not exist")
    else:
        for d in _preset_dirs():
            if (d / f"{text}.yaml").is_file():
                path = d / f"{text}.yaml"
                break
        else:
            raise PresetError(f"unknown preset {text!r}; available presets: {available_presets()}")
    try:
        raw = yaml.safe_load(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise PresetError(f"preset file {str(path)!r}: expected a UTF-8 YAML text file, got binary data") from None
    except OSError as err:
        raise PresetError(f"preset file {str(path)!r}: cannot be read ({err.strerror})") from None
    except yaml.YAMLError as err:
        raise PresetError(f"preset file {str(path)!r} is not valid YAML: {err}") from None
    return preset_from_dict(raw, source=f"preset file {str(path)!r}")
