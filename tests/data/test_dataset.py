"""Demonstration datasets: round trip, semantics of what is stored, determinism, atomic writes, bad input."""

import hashlib
import json
import os
import subprocess
from pathlib import Path

import pytest
import torch

from blrhac_rl import keys, make_population
from blrhac_rl.data import DatasetError, DatasetScale, SplitScale, generate_dataset, load_dataset
from blrhac_rl.data.dataset import shown_rack
from blrhac_rl.data.sampler import make_replay_buffer
from blrhac_rl.presets import PresetError
from capacity_presets import SHELVES, cells
from recipe_process import run_recipe

ROOT = Path(__file__).resolve().parents[2]
TINY = DatasetScale.of("tiny", train=(12, 3), others=(4, 2))


def data_hashes(path: Path) -> dict[str, str]:
    return {
        str(f.relative_to(path)): hashlib.sha256(f.read_bytes()).hexdigest()
        for f in sorted(path.rglob("*"))
        if f.is_file() and f.name != "manifest.json"
    }


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    return generate_dataset("small", TINY, 3, tmp_path_factory.mktemp("ds") / "small", chunk_size=8, progress=False)


def test_round_trip_shapes_ids_and_theta(small_dataset):
    ds = load_dataset(small_dataset, preset="small")
    population = make_population("small", 3)
    for split, scale in [("train", TINY.train), ("test_far", TINY.test_far)]:
        data = ds[split]
        p, e, n = scale.preferences, scale.episodes, 5
        assert tuple(data.transitions.batch_size) == (p, e, n)
        assert torch.equal(data.theta, population[split].theta[:p])
        assert torch.equal(data.mode_id, population[split].mode_id[:p])
        t = data.transitions
        assert torch.equal(t[keys.PREFERENCE_ID].long(), torch.arange(p).view(p, 1, 1).expand(p, e, n))
        assert torch.equal(t[keys.EPISODE_ID].long(), torch.arange(e).view(1, e, 1).expand(p, e, n))
        assert torch.equal(t[keys.STEP_INDEX].long(), torch.arange(n).view(1, 1, n).expand(p, e, n))
        assert torch.equal(t[keys.MODE_ID].long(), data.mode_id.view(p, 1, 1).expand(p, e, n))
    assert ds.manifest["counts"]["train"] == {"preferences": 12, "episodes": 3, "transitions": 180}
    assert ds.manifest["versions"]["torch"] == torch.__version__


def test_stored_transitions_follow_the_greedy_person(small_dataset):
    """Every stored correction is the best remaining (object, vacant location) pair, and the rack evolves."""
    data = load_dataset(small_dataset)["train"]
    t = data.transitions
    for p in range(data.num_preferences):
        theta = data.theta[p]
        for e in range(data.num_episodes):
            rack = torch.zeros(5, dtype=torch.long)
            for s in range(5):
                row = t[p, e, s]
                assert torch.equal(row[keys.RACK].long(), rack)
                remaining = row[keys.REMAINING].long()
                obj, corr = int(row[keys.OBJECT]), int(row[keys.CORRECTION])
                possible = (remaining > 0).unsqueeze(1) & (rack == 0).unsqueeze(0)
                assert remaining[obj] > 0 and rack[corr] == 0
                assert theta[obj, corr] == theta.masked_fill(~possible, -torch.inf).max()
                assert int(row[keys.ACTION]) == corr and int(row[keys.REWARD]) == 1
                rack[corr] = obj + 1
            assert int(t[p, e, 0][keys.REMAINING].sum()) == 5
    # Every location is corrected once per episode (N = L, capacity 1), so the authors' class-balanced BC weights
    # (scikit-learn's 'balanced' over the training corrections, trainers.py) are all 1: their loss is ours.
    assert (t[keys.CORRECTION].long().sort(-1).values == torch.arange(5)).all()


def test_same_seed_gives_byte_identical_data_and_other_seed_differs(tmp_path, small_dataset):
    again = generate_dataset("small", TINY, 3, tmp_path / "again", chunk_size=8, progress=False)
    assert data_hashes(again) == data_hashes(small_dataset)
    other = generate_dataset("small", TINY, 4, tmp_path / "other", chunk_size=8, progress=False)
    assert data_hashes(other) != data_hashes(small_dataset)


def test_same_config_is_reused_and_other_config_refused_untouched(tmp_path):
    out = generate_dataset("small", TINY, 0, tmp_path / "d", progress=False)
    before = data_hashes(out)
    mtime = (out / "manifest.json").stat().st_mtime_ns
    assert generate_dataset("small", TINY, 0, out, progress=False) == out
    assert (out / "manifest.json").stat().st_mtime_ns == mtime
    with pytest.raises(DatasetError, match="already holds"):
        generate_dataset("small", TINY, 1, out, progress=False)
    with pytest.raises(DatasetError, match="already holds"):
        generate_dataset("medium", TINY, 0, out, progress=False)
    assert data_hashes(out) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "temp dirs left behind"


def test_loader_errors(tmp_path, small_dataset):
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="manifest.json"):
        load_dataset(tmp_path / "empty")
    with pytest.raises(DatasetError, match="preset.name: dataset .* was made with 'small', expected 'medium'"):
        load_dataset(small_dataset, preset="medium")
    copy = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(small_dataset), str(copy)], check=True)
    with open(copy / "train" / "transitions" / "rack.memmap", "r+b") as f:
        f.truncate(10)
    with pytest.raises(DatasetError, match="rack.memmap has 10 bytes"):
        load_dataset(copy)
    os.remove(copy / "train" / "transitions" / "rack.memmap")
    with pytest.raises(DatasetError, match="missing data file"):
        load_dataset(copy)
    with pytest.raises(DatasetError, match="not 'nope'"):
        load_dataset(small_dataset)["nope"]


@pytest.mark.parametrize(
    "scale, match",
    [
        (DatasetScale(train=SplitScale(episodes=0)), "scale.train.episodes"),
        (DatasetScale(eval=SplitScale(preferences=0)), "scale.eval.preferences"),
        (DatasetScale(test=SplitScale(preferences=101)), "scale.test.preferences"),
        ("huge", "scale: expected one of"),
    ],
)
def test_bad_scale_is_refused_before_any_work(tmp_path, scale, match):
    with pytest.raises(PresetError, match=match):
        generate_dataset("small", scale, 0, tmp_path / "d", progress=False)
    assert not (tmp_path / "d").exists()


def test_history_windows_cross_episode_and_zero_shot(small_dataset):
    data = load_dataset(small_dataset)["train"]
    index = data.flat_index(torch.tensor([1, 2]), torch.tensor([1, 0]), torch.tensor([2, 0]))
    k = 8
    cross = data.windows(index, k, cross_episode=True)
    zero = data.windows(index, k, cross_episode=False)
    # person 1, episode 1, step 2: 5 steps of episode 0 + 3 of episode 1 across episodes; 3 within it
    assert cross[keys.HISTORY][keys.VALID][0].tolist() == [True] * 8
    assert zero[keys.HISTORY][keys.VALID][0].tolist() == [False] * 5 + [True] * 3
    # the very first step of a person has only itself
    assert cross[keys.HISTORY][keys.VALID][1].tolist() == [False] * 7 + [True]
    hist = cross[keys.HISTORY]
    flat = data.flat
    assert torch.equal(hist[keys.OBJECT][0], flat[keys.OBJECT][index[0] - 7 : index[0] + 1].long())
    assert torch.equal(hist[keys.CORRECTION][0, :-1], flat[keys.CORRECTION][index[0] - 7 : index[0]].long())
    assert (hist[keys.CORRECTION][:, -1] == -1).all(), "the label must not leak into the history"
    assert torch.equal(cross[keys.CORRECTION], flat[keys.CORRECTION][index].long())
    assert torch.equal(cross[keys.ACTION_MASK], flat[keys.RACK][index] == 0)
    assert (zero[keys.HISTORY][keys.OBJECT][0, :5] == -1).all()


def test_the_authors_rack_places_this_episodes_objects_where_the_first_episode_placed_its_own(small_dataset):
    """first_sequence_rack against their generator's loop, step by step (``rack[sequences[t-1][7]] = object``,
    the location read from the split's first sequence); the vacancy mask still reads the true placements."""
    data = load_dataset(small_dataset)["train"]
    shown = shown_rack(data, "first_sequence")
    assert shown_rack(data, "episode") is data
    first = data.transitions[keys.CORRECTION][0, 0].tolist()
    for p in range(data.num_preferences):
        for e in range(data.num_episodes):
            rack = [0] * 5
            for t in range(data.horizon):
                assert shown.transitions[keys.RACK][p, e, t].tolist() == rack, (p, e, t)
                rack[first[t]] = int(data.transitions[keys.OBJECT][p, e, t]) + 1
    # the first episode is the one whose locations are read: its rack is its own; the others' are not
    assert torch.equal(shown.transitions[keys.RACK][0, 0], data.transitions[keys.RACK][0, 0])
    assert not torch.equal(shown.transitions[keys.RACK], data.transitions[keys.RACK])
    index = torch.arange(len(data))
    theirs, ours = shown.windows(index, 8, cross_episode=False), data.windows(index, 8, cross_episode=False)
    assert torch.equal(theirs[keys.ACTION_MASK], ours[keys.ACTION_MASK])  # vacancy: the true rack
    assert torch.equal(theirs[keys.RACK], shown.flat[keys.RACK].long())
    assert torch.equal(theirs[keys.HISTORY][keys.OBJECT], ours[keys.HISTORY][keys.OBJECT])
    assert not torch.equal(theirs[keys.HISTORY][keys.RACK], ours[keys.HISTORY][keys.RACK])
    buffer = make_replay_buffer(shown, 16, 8, seed=0, cross_episode=False)  # the training windows: the same view
    batch = buffer.sample()
    assert torch.equal(batch[keys.ACTION_MASK], data.flat[keys.RACK][batch["index"]] == 0)
    assert torch.equal(batch[keys.RACK], shown.flat[keys.RACK][batch["index"]].long())
    with pytest.raises(ValueError, match="rack"):
        shown_rack(data, "last_sequence")


def test_a_dataset_of_a_preset_with_capacities(tmp_path):
    """SHELVES (3 locations of 2 places, 5 objects): the rack has a cell per place, each object lands in the next
    free place of its location, the vacancy mask of the windows counts free places, and the data are
    reproducible and recorded with the capacity."""
    out = generate_dataset(SHELVES, TINY, 0, tmp_path / "d", progress=False)
    ds = load_dataset(out, preset=SHELVES)
    assert ds.manifest["preset"]["capacity"] == 2 and ds.preset == SHELVES
    data = ds["train"]
    t = data.transitions
    assert t[keys.RACK].shape == (12, 3, 5, 6) and data.places == SHELVES.places
    for p in range(data.num_preferences):
        theta = data.theta[p]
        for e in range(data.num_episodes):
            rack, free = torch.zeros(6, dtype=torch.long), torch.full((3,), 2)
            for s in range(5):
                row = t[p, e, s]
                assert torch.equal(row[keys.RACK].long(), rack)
                remaining = row[keys.REMAINING].long()
                obj, corr = int(row[keys.OBJECT]), int(row[keys.CORRECTION])
                possible = (remaining > 0).unsqueeze(1) & (free > 0).unsqueeze(0)
                assert theta[obj, corr] == theta.masked_fill(~possible, -torch.inf).max()
                rack[cells(SHELVES, corr).start + 2 - free[corr]] = obj + 1
                free[corr] -= 1
    index = torch.arange(len(data))
    windows = data.windows(index, 8)
    racks = data.flat[keys.RACK].long()
    free = torch.stack([(racks[:, cells(SHELVES, l)] == 0).sum(-1) for l in range(3)], -1)
    assert torch.equal(windows[keys.ACTION_MASK], free > 0)
    assert not windows[keys.ACTION_MASK][data.flat[keys.STEP_INDEX].long() == 4].all(-1).any()  # 4 placed: one full
    assert windows[keys.HISTORY][keys.RACK].shape == (len(data), 8, 6)
    batch = make_replay_buffer(data, 16, 8, seed=0).sample()  # the training windows: the same vacancy
    assert torch.equal(batch[keys.ACTION_MASK], free[batch["index"]] > 0)
    again = generate_dataset(SHELVES, TINY, 0, tmp_path / "again", progress=False)
    assert data_hashes(again) == data_hashes(out)
    with pytest.raises(DatasetError, match="preset.capacity: dataset .* was made with 2, expected 3"):
        load_dataset(out, preset=SHELVES.replace(capacity=3))
    with pytest.raises(DatasetError, match="preset.capacity"):
        load_dataset(out, preset=SHELVES.replace(capacity=1, num_instances=3))
    with pytest.raises(ValueError, match="rack: first_sequence .* capacity 1"):
        shown_rack(data, "first_sequence")


def test_generate_recipe_writes_and_prints(tmp_path):
    out = tmp_path / "data"
    proc = run_recipe(
        "generate.py", "env=kitchen", "scale=quick", "seed=1", f"out_dir={out}", "progress=false", cwd=tmp_path, env=os.environ
    )
    assert proc.returncode == 0, proc.stderr
    assert "preset kitchen: 12 objects x 8 locations" in proc.stdout
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["preset"]["name"] == "kitchen" and manifest["seed"] == 1
    bad = run_recipe("generate.py", "env=nope", f"out_dir={tmp_path / 'x'}", cwd=tmp_path, env=os.environ)
    assert bad.returncode != 0 and "available presets" in bad.stderr
    assert not (tmp_path / "x").exists()
