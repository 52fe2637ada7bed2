"""Live history windows equal the windows read from a stored dataset of the same interaction."""

import torch
from tensordict import TensorDict

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.data.live import LiveHistory

TINY = DatasetScale.of("tiny", train=(3, 3), others=(1, 1))


def test_live_windows_match_stored_windows(tmp_path):
    split = load_dataset(generate_dataset("kitchen", TINY, 0, tmp_path / "d", progress=False))["train"]
    k, n = 12, split.horizon
    live = LiveHistory(split.num_preferences, k, 12, 8)
    for episode in range(split.num_episodes):
        if episode:
            live.new_episode()
        for t in range(n):
            rows = split.transitions[:, episode, t]
            obs = TensorDict(
                {key: rows[key].long() for key in (keys.OBJECT, keys.RACK, keys.REMAINING, keys.STEP_INDEX)},
                batch_size=[split.num_preferences],
            )
            got = live.window(obs)
            index = split.flat_index(torch.arange(split.num_preferences), torch.tensor(episode), torch.tensor(t))
            want = split.windows(index, k, cross_episode=True)
            for key in (keys.OBJECT, keys.ACTION_MASK, keys.RACK, keys.REMAINING, keys.STEP_INDEX, keys.EPISODE_ID):
                assert torch.equal(got[key], want[key]), key
            for key in (keys.OBJECT, keys.CORRECTION, keys.RACK, keys.REMAINING, keys.VALID):
                assert torch.equal(got[keys.HISTORY][key], want[keys.HISTORY][key]), (episode, t, key)
            valid = want[keys.HISTORY][keys.VALID]
            for key in (keys.STEP_INDEX, keys.EPISODE_ID):
                assert torch.equal(got[keys.HISTORY][key][valid], want[keys.HISTORY][key][valid]), key
            live.record(obs, rows[keys.CORRECTION].long())
    live.clear(torch.tensor([True, False, False]))
    window = live.window(obs)
    assert window[keys.HISTORY][keys.VALID][0].sum() == 1 and window[keys.HISTORY][keys.VALID][1].all()
