"""Preset loading and validation: every bad field must fail loudly, naming the field."""

import dataclasses

import pytest
import yaml

from blrhac_rl.presets import (
    MAX_LOCATIONS,
    MAX_OBJECTS,
    MAX_PLACES,
    PersonConfig,
    PopulationConfig,
    Preset,
    PresetError,
    available_presets,
    load_preset,
    preset_from_dict,
)

SHIPPED = available_presets()


def test_the_four_presets_ship():
    assert {"small", "medium", "large", "kitchen"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_preset_loads(name):
    preset = load_preset(name)
    assert isinstance(preset, Preset)
    assert preset.name == name
    assert 1 <= preset.horizon <= preset.num_locations
    assert isinstance(preset.population, PopulationConfig)
    assert isinstance(preset.person, PersonConfig)
    assert load_preset(preset) is preset
    # to_dict is the preset's identity: every field but the display-only location_positions
    assert preset_from_dict(preset.to_dict()) == dataclasses.replace(preset, location_positions=None)
    assert preset.replace().location_positions == preset.location_positions


def test_shipped_sizes_match_the_paper():
    assert [(load_preset(n).num_objects, load_preset(n).num_locations) for n in ("small", "medium", "large")] == [
        (5, 5),
        (10, 10),
        (25, 25),
    ]
    kitchen = load_preset("kitchen")
    assert (kitchen.num_objects, kitchen.num_locations, kitchen.horizon) == (12, 8, 8)
    assert len(kitchen.object_names) == 12 and len(kitchen.location_names) == 8
    positions = dict(zip(kitchen.location_names, kitchen.location_positions))  # drawn where the names say
    assert positions["top_left"] == (0, 0) and positions["bottom_left"] == (2, 0) and positions["bottom_right"] == (2, 2)


def test_unknown_preset_lists_the_available_ones():
    with pytest.raises(PresetError, match="unknown preset 'nope'") as err:
        load_preset("nope")
    for name in SHIPPED:
        assert name in str(err.value)


def _small(**changes):
    data = load_preset("small").to_dict()
    for key, value in changes.items():
        if key in ("population", "person"):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return data


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"num_objects": 0}, "num_objects"),
        ({"num_objects": -3}, "num_objects"),
        ({"num_locations": 0}, "num_locations"),
        ({"num_instances": 0}, "num_instances"),
        ({"num_objects": 2.5}, "num_objects"),
        ({"num_objects": True}, "num_objects"),
        ({"population": {"train": 0}}, "population.train"),
        ({"population": {"test_far": 0}}, "population.test_far"),
        ({"population": {"num_modes": 0}}, "population.num_modes"),
        ({"population": {"num_modes": 1}}, "population.num_modes"),
        ({"num_instances": 6}, "num_instances"),
        ({"population": {"sigma": -0.1}}, "population.sigma"),
        ({"population": {"sigma": "wide"}}, "population.sigma"),
        ({"num_objects": MAX_OBJECTS + 1}, "num_objects"),
        ({"num_locations": MAX_LOCATIONS + 1, "num_objects": 5}, "num_locations"),
        ({"replacement": False, "num_objects": 4}, "replacement"),
        ({"replacement": "yes"}, "replacement"),
        ({"colour": "red"}, "unknown field"),
        ({"population": {"spread": 1.0}}, "population: unknown field"),
        ({"person": {"mood": "happy"}}, "person: unknown field"),
        ({"person": {"pick": "random"}}, "person.pick"),
        ({"person": {"temperature": -1.0}}, "person.temperature"),
        ({"object_names": ["a", "b"]}, "object_names"),
        ({"location_names": ["a", "b", "c", "d", "e", "f"]}, "location_names"),
        ({"object_names": ["a", "a", "b", "c", "d"]}, "object_names"),
        ({"location_positions": [[0, 0]] * 5}, "location_positions"),
        ({"location_positions": [[0, 0], [0, 1], [0, 2], [1, 0]]}, "location_positions"),
        ({"location_positions": [[0, "a"], [0, 1], [0, 2], [1, 0], [1, 1]]}, "location_positions"),
        ({"name": ""}, "name"),
        ({"capacity": 0}, "capacity"),
        ({"capacity": -2}, "capacity"),
        ({"capacity": 1.5}, "capacity"),
        ({"capacity": True}, "capacity"),
        ({"capacity": "two"}, "capacity"),
        ({"capacity": [2, 2]}, "capacity"),
        ({"capacity": [2, 2, 0, 1, 1]}, "capacity[2]"),
        ({"capacity": [2, 2, "x", 1, 1]}, "capacity[2]"),
        ({"capacity": MAX_PLACES // 5 + 1}, "capacity"),
        ({"capacity": 2, "num_instances": 11}, "num_instances"),
        ({"capacity": [2, 1, 1, 1, 1], "num_instances": 7}, "num_instances"),
    ],
)
def test_bad_field_names_the_field(changes, field):
    with pytest.raises(PresetError) as err:
        preset_from_dict(_small(**changes))
    assert field in str(err.value)


def test_bad_field_message_says_what_was_expected():
    with pytest.raises(PresetError, match=r"num_instances: expected N <= num_locations \(5\), got N = 6"):
        preset_from_dict(_small(num_instances=6))
    with pytest.raises(PresetError, match=r"O = 4 < N = 5"):
        preset_from_dict(_small(replacement=False, num_objects=4))


def test_missing_required_field():
    data = _small()
    del data["num_locations"]
    with pytest.raises(PresetError, match="missing required field 'num_locations'"):
        preset_from_dict(data)


def test_largest_allowed_sizes_load():
    preset = preset_from_dict(_small(num_objects=MAX_OBJECTS, num_locations=MAX_LOCATIONS, object_names=None))
    assert (preset.num_objects, preset.num_locations) == (MAX_OBJECTS, MAX_LOCATIONS)


def test_yaml_path_loading(tmp_path):
    raw = _small(name="tiny", num_objects=3, num_locations=4, num_instances=2, replacement=False)
    raw["population"]["sigma"] = 1
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(raw))
    for spec in (path, str(path)):
        preset = load_preset(spec)
        assert (preset.name, preset.num_objects, preset.num_locations, preset.horizon) == ("tiny", 3, 4, 2)
        assert preset.replacement is False
        assert preset.population.sigma == 1.0 and isinstance(preset.population.sigma, float)


def test_yaml_path_errors_name_the_file(tmp_path):
    with pytest.raises(PresetError, match="does not exist"):
        load_preset(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    with pytest.raises(PresetError, match="not valid YAML"):
        load_preset(broken)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_small(num_objects=0)))
    with pytest.raises(PresetError, match=r"bad\.yaml.*num_objects"):
        load_preset(bad)


def test_replace_validates_and_merges_nested_fields():
    small = load_preset("small")
    short = small.replace(num_instances=3, replacement=False)
    assert (short.horizon, short.replacement, short.num_objects) == (3, False, 5)
    wide = small.replace(population={"sigma": 0.5})
    assert wide.population.sigma == 0.5
    assert wide.population.train == small.population.train
    assert small.population.sigma == 0.25
    with pytest.raises(PresetError, match="num_instances"):
        small.replace(num_instances=9)
    with pytest.raises(PresetError, match="population.sigma"):
        small.replace(population={"sigma": -1})


def test_capacity_defaults_to_one_and_stays_out_of_the_record():
    """Every preset without the field holds one object per location, and records (to_dict: datasets,
    checkpoints, session databases) exactly what it did before capacities existed."""
    for name in SHIPPED:
        preset = load_preset(name)
        assert preset.capacity == 1 and preset.capacities == (1,) * preset.num_locations
        assert preset.num_places == preset.num_locations == preset.horizon or preset.num_instances is not None
        assert "capacity" not in preset.to_dict() and preset.places.single
    assert preset_from_dict({**_small(), "capacity": None}).capacity == 1
    assert preset_from_dict({**_small(), "capacity": [1] * 5}) == load_preset("small")


def test_capacities_per_location_or_for_all():
    small = load_preset("small")
    two = small.replace(capacity=2)
    assert two.capacities == (2,) * 5 and two.num_places == 10 and two.horizon == 10  # None: every place filled
    assert two.to_dict()["capacity"] == 2 and small.replace(capacity=[2] * 5) == two  # equal values: one number
    mixed = small.replace(capacity=[2, 1, 3, 1, 2], num_instances=8)
    assert mixed.capacity == (2, 1, 3, 1, 2) and mixed.num_places == 9 and mixed.horizon == 8
    assert mixed.to_dict()["capacity"] == [2, 1, 3, 1, 2]
    assert preset_from_dict(mixed.to_dict()) == mixed
    places = mixed.places
    assert places.size == 9 and places.location.tolist() == [0, 0, 1, 2, 2, 2, 3, 4, 4]
    assert places.offset.tolist() == [0, 2, 3, 6, 7] and not places.single
    assert small.replace(capacity=2, num_instances=10).horizon == 10  # more objects than locations


def test_capacity_message_says_what_was_expected():
    with pytest.raises(PresetError, match=r"num_instances: expected N <= the number of places \(9, the capacities summed\), got N = 10"):
        preset_from_dict(_small(capacity=[2, 1, 3, 1, 2], num_instances=10))
    with pytest.raises(PresetError, match=r"capacity: expected one capacity per location \(5\), got 2"):
        preset_from_dict(_small(capacity=[2, 2]))


def test_capacity_from_yaml(tmp_path):
    path = tmp_path / "shelves.yaml"
    path.write_text(yaml.safe_dump({**_small(name="shelves", num_objects=4, num_locations=3, object_names=None),
                                    "capacity": 2, "num_instances": 5}))
    preset = load_preset(path)
    assert (preset.num_locations, preset.num_places, preset.horizon) == (3, 6, 5)


def test_split_size():
    pop = load_preset("small").population
    assert [pop.split_size(s) for s in ("train", "eval", "test", "test_far")] == [1000, 100, 100, 100]
    with pytest.raises(PresetError, match="split"):
        pop.split_size("validation")


@pytest.mark.cost(7)
def test_presets_ship_inside_the_wheel(tmp_path):
    """A user who installs the wheel (no source checkout) still finds every shipped preset."""
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    import shutil

    root = Path(__file__).resolve().parents[1]
    source = tmp_path / "source"  # build from a copy: setuptools writes build/ and *.egg-info next to the sources
    shutil.copytree(root, source, ignore=shutil.ignore_patterns(".git", "results", "build", "*.egg-info", "wandb", "__pycache__", "outputs"))
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "wheel"), str(source)],
        capture_output=True, text=True, cwd=tmp_path,
    )
    assert build.returncode == 0, build.stderr[-2000:]
    (wheel,) = (tmp_path / "wheel").glob("*.whl")
    target = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        zf.extractall(target)
    assert {f"blrhac_rl/_presets/{p}.yaml" for p in ("small", "medium", "large", "kitchen")} <= set(names)
    packages = {p.parent.relative_to(root).as_posix() for p in (root / "blrhac_rl").rglob("__init__.py")}
    missing = sorted(p for p in packages if f"{p}/__init__.py" not in names)
    assert not missing, f"subpackages missing from the wheel (pyproject packages): {missing}"
    probe = subprocess.run(
        [sys.executable, "-c", "import blrhac_rl, blrhac_rl.config, blrhac_rl.studies.reproduce; "
         "print(blrhac_rl.__file__); print(blrhac_rl.available_presets())"],
        capture_output=True, text=True, cwd=tmp_path, env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
    )
    assert probe.returncode == 0, probe.stderr[-2000:]
    assert str(target) in probe.stdout and "'kitchen', 'large', 'medium', 'small'" in probe.stdout
