"""Live history windows equal the windows read from a stored dataset of the same interaction."""

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.data.dataset import first_sequence_rack
from blrhac_rl.data.live import LiveHistory
from blrhac_rl.presets import load_preset
from capacity_presets import SHELVES

TINY = DatasetScale.of("tiny", train=(3, 3), others=(1, 1))


@pytest.mark.parametrize("preset, rack, padding", [
    ("kitchen", "episode", "left_pad"), ("kitchen", "first_sequence", "left_pad"), ("kitchen", "episode", "first_step"),
    ("kitchen", "first_sequence", "first_step"), (SHELVES, "episode", "left_pad"), (SHELVES, "episode", "first_step"),
], ids=["kitchen-episode-left_pad", "kitchen-first_sequence-left_pad", "kitchen-episode-first_step",
        "kitchen-first_sequence-first_step", "shelves-episode-left_pad", "shelves-episode-first_step"])
def test_live_windows_match_stored_windows(tmp_path, preset, rack, padding):
    """Ours, the authors' rack (issue 16, fact 8) and their padding (fact 1): live windows given the split's
    first sequence show the rack their generator writes, and the vacancy mask reads the true one; with their
    padding they stay in the episode, padded with its first step, the label of its first decision included (the
    observation's ``leaked_label``), as the stored windows of a model trained that way are. With capacities
    (SHELVES) the racks have a cell per place and the vacancy mask counts free places, live as stored."""
    preset = load_preset(preset)
    o, l = preset.num_objects, preset.num_locations
    stored = load_dataset(generate_dataset(preset, TINY, 0, tmp_path / "d", progress=False))["train"]
    split = stored if rack == "episode" else first_sequence_rack(stored)
    first = None if rack == "episode" else stored.transitions[keys.CORRECTION][0, 0]
    k, n = 12, split.horizon
    live = LiveHistory(split.num_preferences, k, o, l, first_sequence=first, padding=padding, places=preset.places)
    assert live.needs_label == (padding == "first_step")
    for episode in range(split.num_episodes):
        if episode:
            live.new_episode()
        for t in range(n):
            rows = stored.transitions[:, episode, t]  # what the env shows: the true rack
            obs = TensorDict(
                {key: rows[key].long() for key in (keys.OBJECT, keys.RACK, keys.REMAINING, keys.STEP_INDEX)},
                batch_size=[split.num_preferences],
            )
            if padding == "first_step":
                if t == 0:
                    with pytest.raises(ValueError, match=keys.LEAKED_LABEL):
                        live.window(obs)
                obs.set(keys.LEAKED_LABEL, rows[keys.CORRECTION].long())
            got = live.window(obs)
            index = split.flat_index(torch.arange(split.num_preferences), torch.tensor(episode), torch.tensor(t))
            want = split.windows(index, k, cross_episode=padding == "left_pad", padding=padding)
            for key in (keys.OBJECT, keys.ACTION_MASK, keys.RACK, keys.REMAINING, keys.STEP_INDEX, keys.EPISODE_ID):
                assert torch.equal(got[key], want[key]), key
            for key in (keys.OBJECT, keys.CORRECTION, keys.RACK, keys.REMAINING, keys.VALID):
                assert torch.equal(got[keys.HISTORY][key], want[keys.HISTORY][key]), (episode, t, key)
            valid = want[keys.HISTORY][keys.VALID]
            for key in (keys.STEP_INDEX, keys.EPISODE_ID):
                assert torch.equal(got[keys.HISTORY][key][valid], want[keys.HISTORY][key][valid]), key
            live.record(obs, rows[keys.CORRECTION].long())
    if first is not None or padding == "first_step":  # the shown rack's and the padding's state travel with the rest
        again = LiveHistory(split.num_preferences, k, o, l, first_sequence=first, padding=padding, places=preset.places)
        again.load_state_dict(live.state_dict())
        assert (again.window(obs) == live.window(obs)).all()
    live.clear(torch.tensor([True, False, False]))
    window = live.window(obs)
    if padding == "left_pad":
        assert window[keys.HISTORY][keys.VALID][0].sum() == 1 and window[keys.HISTORY][keys.VALID][1].all()
    else:  # a new person's window is their current step again, its leaked label K - 1 times
        history = window[keys.HISTORY]
        assert (history[keys.CORRECTION][0, :-1] == obs[keys.LEAKED_LABEL][0]).all() and history[keys.CORRECTION][0, -1] == -1
        assert not torch.equal(history[keys.OBJECT][1], history[keys.OBJECT][1, -1].expand(k))


@pytest.mark.parametrize("first, match", [
    ([0, 0, 1], "distinct locations"), ([0, 8], r"in \[0, 8\)"), ([[0, 1]], "1-D integer"), ([0.5], "1-D integer"),
])
def test_a_first_sequence_that_is_not_distinct_locations_is_refused(first, match):
    with pytest.raises(ValueError, match=match):
        LiveHistory(2, 4, 12, 8, first_sequence=torch.tensor(first))


def test_the_authors_rack_and_mismatched_places_are_refused_with_capacities():
    with pytest.raises(ValueError, match="rack: first_sequence .* capacity 1"):
        LiveHistory(2, 4, 4, 3, first_sequence=torch.tensor([0, 1, 2]), places=SHELVES.places)
    with pytest.raises(ValueError, match="places: expected the places of 5 locations"):
        LiveHistory(2, 4, 4, 5, places=SHELVES.places)
