"""Pretraining batches through the replay buffer: same batches as the counter-based formula, exact resume."""

import io

import pytest
import torch

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.data.dataset import WINDOW_FIELDS
from blrhac_rl.data.sampler import WindowSampler, make_replay_buffer
from blrhac_rl.seeding import derive_seed

TINY = DatasetScale.of("tiny", train=(12, 3), others=(2, 1))
SEED = 5


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    path = generate_dataset("small", TINY, 3, tmp_path_factory.mktemp("ds") / "small", chunk_size=8, progress=False)
    return load_dataset(path)["train"]


def expected_batch(split, batch_size, history, seed, step, cross_episode=True):
    """The batch the hand-rolled ``sample_batch`` drew at ``step`` (its index, and its windows)."""
    generator = torch.Generator().manual_seed(derive_seed(seed, "batch", step))
    index = torch.randint(len(split), (batch_size,), generator=generator)
    return index, split.windows(index, history, cross_episode)


def assert_same_batch(batch, index, want):
    assert batch.batch_size == want.batch_size
    assert set(batch.keys(True, True)) == set(want.keys(True, True)) | {"index"}
    for key in want.keys(True, True):
        got, ref = batch.get(key), want.get(key)
        assert got.dtype == ref.dtype and got.shape == ref.shape, key
        assert torch.equal(got, ref), key
    assert batch[keys.HISTORY].batch_size == want[keys.HISTORY].batch_size
    assert torch.equal(batch["index"], index)


@pytest.mark.parametrize("cross_episode", [True, False])
@pytest.mark.parametrize("history", [1, 7])
def test_sample_is_the_counter_based_batch_of_each_step(split, cross_episode, history):
    rb = make_replay_buffer(split, 16, history, SEED, cross_episode=cross_episode)
    for step in range(4):
        index, want = expected_batch(split, 16, history, SEED, step, cross_episode)
        assert_same_batch(rb.sample(), index, want)
    assert rb.sampler.step == 4


def test_cross_episode_reaches_into_earlier_episodes_and_zero_shot_does_not(split):
    cross = make_replay_buffer(split, 64, 7, SEED, cross_episode=True).sample()
    zero = make_replay_buffer(split, 64, 7, SEED, cross_episode=False).sample()
    assert torch.equal(cross["index"], zero["index"])
    hist_cross, hist_zero = cross[keys.HISTORY], zero[keys.HISTORY]
    same_episode = hist_cross[keys.EPISODE_ID] == cross[keys.EPISODE_ID].unsqueeze(1)
    assert (hist_cross[keys.VALID] & ~same_episode).any()
    assert not (hist_zero[keys.VALID] & ~same_episode).any()


def test_storage_views_the_memory_mapped_fields_the_windows_read(split):
    rb = make_replay_buffer(split, 8, 3, SEED)
    held = rb.storage._storage
    assert set(held.keys()) == set(WINDOW_FIELDS)
    for key in WINDOW_FIELDS:
        assert held.get(key).data_ptr() == split.transitions.get(key).data_ptr(), key
    assert len(rb) == len(split)
    with pytest.raises(RuntimeError, match="read-only"):
        rb.extend(rb.sample())


def test_resume_from_sampler_state_replays_the_uninterrupted_batches(split, tmp_path):
    uninterrupted = make_replay_buffer(split, 16, 7, SEED)
    batches = [uninterrupted.sample() for _ in range(6)]

    interrupted = make_replay_buffer(split, 16, 7, SEED)
    for _ in range(3):
        interrupted.sample()
    sampler_state = interrupted.sampler.state_dict()
    assert sampler_state == {"seed": SEED, "step": 3}
    buffer_state = interrupted.state_dict()
    interrupted.dumps(tmp_path / "rb")

    resumed = [make_replay_buffer(split, 16, 7, SEED) for _ in range(4)]
    resumed[0].sampler.load_state_dict(sampler_state)
    resumed[1].sampler.set_step(3)
    resumed[2].load_state_dict(buffer_state)
    resumed[3].loads(tmp_path / "rb")
    for rb in resumed:
        for want in batches[3:]:
            got = rb.sample()
            for key in want.keys(True, True):
                assert torch.equal(got.get(key), want.get(key)), key


def test_buffer_state_holds_no_copy_of_the_data(split):
    rb = make_replay_buffer(split, 16, 7, SEED)
    rb.sample()
    buffer = io.BytesIO()
    torch.save(rb.state_dict(), buffer)
    assert buffer.tell() < 10_000


def test_state_of_another_seed_or_split_is_refused(split):
    rb = make_replay_buffer(split, 16, 7, SEED)
    with pytest.raises(ValueError, match="seed"):
        rb.sampler.load_state_dict({"seed": SEED + 1, "step": 3})
    other = make_replay_buffer(split, 16, 4, SEED)
    with pytest.raises(ValueError, match="history"):
        rb.load_state_dict(other.state_dict())


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"batch_size": 0}, "batch_size"),
        ({"batch_size": 2.5}, "batch_size"),
        ({"batch_size": True}, "batch_size"),
        ({"history": 0}, "history"),
        ({"history": "8"}, "history"),
        ({"seed": -1}, "seed"),
        ({"cross_episode": "yes"}, "cross_episode"),
    ],
)
def test_bad_arguments_are_refused_by_name(split, kwargs, name):
    args = {"batch_size": 16, "history": 7, "seed": SEED, **kwargs}
    with pytest.raises(ValueError, match=rf"^{name}: expected"):
        make_replay_buffer(split, **args)


def test_bad_step_is_refused(split):
    with pytest.raises(ValueError, match="^step: expected"):
        WindowSampler(SEED).set_step(-1)
