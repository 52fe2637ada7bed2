"""Live history windows equal the windows read from a stored dataset of the same interaction."""

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.data.dataset import first_sequence_rack
from blrhac_rl.data.live import LiveHistory

TINY = DatasetScale.of("tiny", train=(3, 3), others=(1, 1))


@pytest.mark.parametrize("rack, padding", [
    ("episode", "left_pad"), ("first_sequence", "left_pad"), ("episode", "first_step"), ("first_sequence", "first_step"),
])
def test_live_windows_match_stored_windows(tmp_path, rack, padding):
    """Ours, the authors' rack (issue 16, fact 8) and their padding (fact 1): live windows given the split's
    first sequence show the rack their generator writes, and the vacancy mask reads the true one; with their
    padding they stay in the episode, padded with its first step, the label of its first decision included (the
    observation's ``leaked_label``), as the stored windows of a model trained that way are."""
    stored = load_dataset(generate_dataset("kitchen", TINY, 0, tmp_path / "d", progress=False))["train"]
    split = stored if rack == "episode" else first_sequence_rack(stored)
    first = None if rack == "episode" else stored.transitions[keys.CORRECTION][0, 0]
    k, n = 12, split.horizon
    live = LiveHistory(split.num_preferences, k, 12, 8, first_sequence=first, padding=padding)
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
        again = LiveHistory(split.num_preferences, k, 12, 8, first_sequence=first, padding=padding)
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
