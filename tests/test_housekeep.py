"""The Housekeep annotations as shipped (hash, shape, the readme's example), the converter's restricted unpickler,
the refusal of edited files, and the people built from the rankings (splits by annotation, test_far from
minority choices, utilities in each annotation's order)."""

import ast
import hashlib
import io
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from blrhac_rl.housekeep import (
    DATA_DIR, LICENCE_FILE, META_FILE, NPZ_FILE, SHIPPED_SHA256, HousekeepDataError, RankUtility,
    allocate_annotations, first_choices, fit_rank_utility, load_annotations, minority_annotations, rank_loglik,
    receptacles, room_ranks,
)
from blrhac_rl.population import make_population
from blrhac_rl.presets import SPLITS, PresetError, available_presets, load_preset

ROOT = Path(__file__).resolve().parents[1]
HOUSEKEEP = [name for name in available_presets() if name.startswith("housekeep_")]


# ---- the shipped data ---------------------------------------------------------------------------------------------

def test_shipped_files_are_the_converted_ones():
    for name, digest in SHIPPED_SHA256.items():
        assert hashlib.sha256((DATA_DIR / name).read_bytes()).hexdigest() == digest, name
    data = load_annotations()
    assert data.ranks.shape == (128, 269, 10) and data.ranks.dtype == np.int8
    assert len(data.objects) == 269 and len(data.rooms) == 17
    assert data.source["repository"] == "yashkant/housekeep" and len(data.source["commit"]) == 40
    assert data.source["sha256"] == "40d083e88eaf4d2eee644c35525c48c44668626f409dd7e76bf99f64aba8f2ca"
    assert "MIT License" in (DATA_DIR / LICENCE_FILE).read_text()


def test_known_entries():
    """The source's own example (read_data.py): pear in the kitchen fridge, over the 10 annotations."""
    data = load_annotations()
    pear = data.object_index("pear")
    assert data.ranks[data.receptacle_index("kitchen", "fridge"), pear].tolist() == [1, -3, -1, 1, -16, 3, 2, -8, 1, 2]
    assert data.room_receptacles[0] == "bathroom|bathtub" and data.room_receptacles[-1] == "utility_room|washer"
    assert len(data.room_indices("kitchen")) == 16 and receptacles(data, "bathroom")[0] == "bathtub"
    # within a room, each annotation ranks its correct places 1..K and its misplaced ones -1..-M
    kitchen = data.ranks[data.room_indices("kitchen")].astype(int)
    for o in range(0, 269, 17):
        for j in range(10):
            ranks = kitchen[:, o, j]
            assert sorted(ranks[ranks > 0]) == list(range(1, (ranks > 0).sum() + 1))


def test_nothing_in_the_package_loads_a_pickle():
    for module in (ROOT / "blrhac_rl").rglob("*.py"):
        tree = ast.parse(module.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
                assert not any(n.split(".")[0] in ("pickle", "dill", "joblib") for n in names), module
            if isinstance(node, ast.keyword) and node.arg == "allow_pickle":
                assert isinstance(node.value, ast.Constant) and node.value.value is False, module


@pytest.fixture
def shipped_copy(tmp_path):
    copy = tmp_path / "data"
    shutil.copytree(DATA_DIR, copy)
    return copy


def _refused(directory, name, **kwargs):
    load_annotations.cache_clear()
    try:
        with pytest.raises(HousekeepDataError) as err:
            load_annotations(directory, **kwargs)
    finally:
        load_annotations.cache_clear()
    message = str(err.value)
    assert "\n" not in message and str(directory / name) in message and "corrupted or was edited" in message
    return message


def test_a_corrupted_npz_is_refused(shipped_copy):
    raw = bytearray((shipped_copy / NPZ_FILE).read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (shipped_copy / NPZ_FILE).write_bytes(bytes(raw))
    _refused(shipped_copy, NPZ_FILE)
    _refused(shipped_copy, NPZ_FILE, pinned=False)  # against the sha256 its JSON records


def test_an_edited_json_is_refused(shipped_copy):
    text = (shipped_copy / META_FILE).read_text().replace('"pear"', '"apple_pie"')
    (shipped_copy / META_FILE).write_text(text)
    _refused(shipped_copy, META_FILE)


def test_a_missing_file_is_named(shipped_copy):
    (shipped_copy / NPZ_FILE).unlink()
    load_annotations.cache_clear()
    with pytest.raises(HousekeepDataError, match="cannot be read"):
        load_annotations(shipped_copy)
    load_annotations.cache_clear()


# ---- the converter ------------------------------------------------------------------------------------------------

LICENCE = "MIT License\n\nCopyright (c) 2022, Yash Kant and Others.\n\nPermission is hereby granted, free of charge..."
COMMIT = "ab" * 20


def _source_npy(path: Path, ranks=None) -> Path:
    """A small data.npy as the source is written: a pickled 0-d object array holding the dict (numpy str names)."""
    ranks = np.array([[[1, -1, 0], [2, 1, -1]], [[0, 1, 1], [1, -2, 2]]], dtype=np.int64) if ranks is None else ranks
    data = {"ranks": ranks, "objects": [np.str_("pear"), np.str_("mug")],
            "room_receptacles": [np.str_("kitchen|fridge"), np.str_("kitchen|shelf")]}
    np.save(path, np.array(data, dtype=object), allow_pickle=True)
    return path


def _convert(tmp_path, npy):
    (tmp_path / "license.txt").write_text(LICENCE)
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "convert_housekeep.py"), "--npy", str(npy), "--licence",
                           str(tmp_path / "license.txt"), "--commit", COMMIT, "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, cwd=tmp_path)


def test_the_converter_writes_what_the_package_reads(tmp_path):
    proc = _convert(tmp_path, _source_npy(tmp_path / "data.npy"))
    assert proc.returncode == 0, proc.stderr
    load_annotations.cache_clear()
    data = load_annotations(tmp_path / "out", pinned=False)
    load_annotations.cache_clear()
    assert data.ranks.dtype == np.int8 and data.ranks[:, 1, 2].tolist() == [-1, 2]
    assert data.objects == ("pear", "mug") and data.rooms == ("kitchen",)
    assert data.source["commit"] == COMMIT
    assert data.source["sha256"] == hashlib.sha256((tmp_path / "data.npy").read_bytes()).hexdigest()
    assert (tmp_path / "out" / LICENCE_FILE).read_text() == LICENCE
    first = (tmp_path / "out" / NPZ_FILE).read_bytes()
    assert _convert(tmp_path, tmp_path / "data.npy").returncode == 0
    assert (tmp_path / "out" / NPZ_FILE).read_bytes() == first, "the same source must give the same bytes"


class _Boom:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_the_converter_refuses_any_other_global_and_never_runs_it(tmp_path):
    marker = tmp_path / "ran"
    payload = np.array({"ranks": _Boom(str(marker)), "objects": [], "room_receptacles": []}, dtype=object)
    np.save(tmp_path / "evil.npy", payload, allow_pickle=True)
    proc = _convert(tmp_path, tmp_path / "evil.npy")
    assert proc.returncode != 0 and "refused: global pathlib" in proc.stderr, proc.stderr
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_the_converter_refuses_other_arrays(tmp_path):
    proc = _convert(tmp_path, _source_npy(tmp_path / "f.npy", ranks=np.zeros((2, 2, 3))))
    assert proc.returncode != 0 and "dtype 'f8'" in proc.stderr and not (tmp_path / "out").exists()
    raw = pickle.dumps(np.array({"x": 1}, dtype=object), protocol=2)  # a pickle without the .npy header
    (tmp_path / "bare.npy").write_bytes(raw)
    proc = _convert(tmp_path, tmp_path / "bare.npy")
    assert proc.returncode != 0 and "version 1.0 .npy" in proc.stderr


# ---- people from the rankings -------------------------------------------------------------------------------------

def test_room_ranks_reranks_a_subset_in_each_annotations_order():
    data = load_annotations()
    full = room_ranks(data, "kitchen", ("pear",), receptacles(data, "kitchen"))
    some = ("fridge", "counter", "shelf", "sink")
    sub = room_ranks(data, "kitchen", ("pear",), some)
    idx = [receptacles(data, "kitchen").index(r) for r in some]
    for j in range(10):
        for sign in (1, -1):
            kept = full[0, j, idx]
            order = np.argsort(np.where(sign * kept > 0, sign * kept, 99), kind="stable")
            ranked = sign * sub[0, j, order][: (sign * kept > 0).sum()]
            assert ranked.tolist() == list(range(1, len(ranked) + 1))
        assert ((sub[0, j] > 0) == (full[0, j, idx] > 0)).all() and ((sub[0, j] == 0) == (full[0, j, idx] == 0)).all()


def test_minority_and_first_choices_on_hand_made_ranks():
    # one object, 5 annotations over 3 locations: first choices 0, 0, 0, 1, 2 -> 1 and 2 are minority
    ranks = np.array([[[1, 2, 0], [1, -1, 2], [1, 0, 0], [2, 1, -1], [0, -1, 1]]])
    assert first_choices(ranks).tolist() == [[0, 0, 0, 1, 2]]
    assert minority_annotations(ranks).tolist() == [[False, False, False, True, True]]


def test_utilities_keep_the_annotations_order():
    ranks = np.array([[[3, 1, -1, 0, 2, -2]]])
    u = RankUtility()(ranks)[0, 0]
    assert list(np.argsort(-u, kind="stable")) == [1, 4, 0, 2, 5, 3]
    assert u[2] == u[5] > u[3]  # the misplaced places tie, above the implausible one
    u = RankUtility(gamma=1e-3, misplaced=1e-3, implausible=1e-3)(ranks)[0, 0]
    assert u[1] > u[4] > u[0] > u[2] > u[3]


@pytest.mark.parametrize("name", HOUSEKEEP)
def test_people_are_annotations_split_by_annotation(name):
    preset = load_preset(name)
    pop = make_population(preset, 0)
    cfg = preset.population
    ranks = room_ranks(load_annotations(), cfg.room, preset.object_names, preset.location_names)
    utility = torch.as_tensor(RankUtility()(ranks), dtype=torch.float32)
    used = {}
    for split in SPLITS:
        people = pop[split]
        assert people.theta.shape == (cfg.split_size(split), preset.num_objects, preset.num_locations)
        objects = torch.arange(preset.num_objects)
        assert torch.equal(people.theta, utility[objects, people.annotation])  # each row is one annotation
        used[split] = [set(people.annotation[:, o].tolist()) for o in range(preset.num_objects)]
    held = {"eval": cfg.eval_annotations, "test": cfg.test_annotations, "test_far": cfg.far_annotations}
    minority = minority_annotations(ranks)
    for o in range(preset.num_objects):
        for a in SPLITS:
            for b in SPLITS:
                assert a == b or not used[a][o] & used[b][o], (a, b, o)
        for split, count in held.items():
            assert len(used[split][o]) == count
        assert all(minority[o, j] for j in used["test_far"][o])
        assert len(used["train"][o]) == 10 - sum(held.values())
    # the majority theta points at the train annotations' most common first choice
    first = first_choices(ranks)
    for o in range(preset.num_objects):
        votes = np.bincount([first[o, j] for j in used["train"][o]], minlength=preset.num_locations)
        assert votes[int(pop.majority[o].argmax())] == votes.max()
    assert pop.centres is None and (pop["test"].mode_id == 0).all()


def test_housekeep_population_is_deterministic_per_seed():
    a, b, c = (make_population("housekeep_kitchen", s) for s in (3, 3, 4))
    for split in SPLITS:
        assert torch.equal(a[split].theta, b[split].theta) and torch.equal(a[split].annotation, b[split].annotation)
        assert not torch.equal(a[split].annotation, c[split].annotation)


def test_test_far_people_disagree_with_the_majority():
    pop = make_population("housekeep_kitchen", 0)
    majority = pop.majority.argmax(1)
    agree = {split: float((pop[split].theta.argmax(2) == majority).double().mean()) for split in ("test", "test_far")}
    assert agree["test_far"] < 0.5 * agree["test"], agree


def test_the_rank_utility_fit_reads_agreement():
    """People who rank alike give a sharper fitted utility (larger gamma) than people who rank at random, and
    the fit is a maximum of the likelihood."""
    rng = np.random.default_rng(0)
    o, j, l = 20, 8, 6
    alike = np.tile(np.argsort(rng.random((o, 1, l)), -1) + 1, (1, j, 1))
    swap = rng.random((o, j)) < 0.2  # a few people swap their first two places
    first, second = (alike == 1), (alike == 2)
    alike = np.where(swap[..., None] & first, 2, np.where(swap[..., None] & second, 1, alike))
    scattered = np.argsort(rng.random((o, j, l)), -1) + 1
    pool = np.tile(np.arange(j), (o, 1))
    sharp, flat = fit_rank_utility(alike, pool), fit_rank_utility(scattered, pool)
    assert sharp.gamma > 5 * flat.gamma
    best = rank_loglik(alike, pool, torch.tensor(np.log(sharp.as_tuple())))
    for factor in (0.8, 1.25):
        assert best >= rank_loglik(alike, pool, torch.tensor(np.log([sharp.gamma * factor, sharp.misplaced, sharp.implausible])))


def test_allocation_names_an_object_without_enough_minority_annotations():
    ranks = np.array([[[1, 2]] * 10])  # everybody agrees: no minority annotation
    with pytest.raises(HousekeepDataError, match="'mug': 0 minority annotations"):
        allocate_annotations(ranks, {"eval": 1, "test": 2, "test_far": 2}, torch.Generator().manual_seed(0), ("mug",))


# ---- the presets --------------------------------------------------------------------------------------------------

def test_the_shipped_presets_are_what_the_rule_writes(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "housekeep_presets.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert len(HOUSEKEEP) >= 4 and "housekeep_kitchen" in HOUSEKEEP


def _kitchen_raw():
    return yaml.safe_load((ROOT / "envs" / "housekeep_kitchen.yaml").read_text())


@pytest.mark.parametrize("change, match", [
    (lambda d: d["population"].update(room="attic"), "population.room: expected one of the Housekeep rooms"),
    (lambda d: d["object_names"].__setitem__(0, "unicorn"), "'unicorn' is not one of the 269 Housekeep objects"),
    (lambda d: d["location_names"].__setitem__(0, "bathtub"), "receptacle: expected one of"),
    (lambda d: d["population"].update(sigma=0.5), r"field\(s\) \['sigma'\] do not apply to kind 'housekeep'"),
    (lambda d: d["population"].update(test_annotations=7), "hold out 10 of each object's 10"),
    (lambda d: d["population"].update(kind="people"), "population.kind: expected one of"),
    (lambda d: d.pop("object_names"), "needs object_names"),
])
def test_bad_housekeep_presets_are_refused(change, match):
    raw = _kitchen_raw()
    change(raw)
    with pytest.raises(PresetError, match=match):
        load_preset(raw)


def test_a_modes_preset_refuses_housekeep_fields_and_keeps_its_identity():
    raw = yaml.safe_load((ROOT / "envs" / "small.yaml").read_text())
    raw["population"]["room"] = "kitchen"
    with pytest.raises(PresetError, match=r"\['room'\] do not apply to kind 'modes'"):
        load_preset(raw)
    assert set(load_preset("small").to_dict()["population"]) == {"num_modes", "sigma", "train", "eval", "test", "test_far"}
    kitchen = load_preset("housekeep_kitchen")
    assert kitchen.replace(num_instances=4).population == kitchen.population
