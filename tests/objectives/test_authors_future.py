"""The authors' theta loss (issue 16, fact 14) against a transcription of their train_step written from its
description: one window at a time, ``nn.CrossEntropyLoss(reduction='sum')`` per offset, divided by the count of
windows past the episode's end at that offset."""

import pytest
import torch
from torch import nn

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.data.dataset import episode_rest
from blrhac_rl.data.sampler import make_replay_buffer
from blrhac_rl.errors import ConfigError
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.objectives import make_bc_loss
from blrhac_rl.training.config import OptimConfig, PretrainConfig, TrainConfig

TINY = DatasetScale.of("tiny", train=(40, 4), others=(10, 2))
MODEL = ModelConfig(backbone="transformer", head="prior", history=8, d_model=16, num_layers=1, num_heads=2, head_dropout=0.0)


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    return load_dataset(generate_dataset("small", TINY, 0, tmp_path_factory.mktemp("af") / "small", progress=False))["train"]


def their_loss(theta_hat, split, index):
    """Their SequenceTrainer.train_step (policy IRL), a window at a time: offset k of window b is its episode's
    step s_b + k; inside when s_b + k <= N - 2 (their mask marks s_b + k + 1 >= N); the offset's summed
    cross-entropy over the windows inside, over all L locations, divided by the windows past, skipped when none
    is; the total over N - 1."""
    tr = split.transitions
    n = split.horizon
    cross_entropy = nn.CrossEntropyLoss(reduction="sum")
    total = theta_hat.new_zeros(())
    for k in range(n - 1):
        past = 0
        term = theta_hat.new_zeros(())
        for b, flat in enumerate(index.tolist()):
            p, rest = divmod(flat, split.num_episodes * n)
            e, s = divmod(rest, n)
            if s + k >= n - 1:
                past += 1
                continue
            obj, corr = int(tr[keys.OBJECT][p, e, s + k]), int(tr[keys.CORRECTION][p, e, s + k])
            term = term + cross_entropy(theta_hat[b, obj].unsqueeze(0), torch.tensor([corr]))
        if past:
            total = total + term / past
    return total / (n - 1)


def test_the_loss_and_its_gradient_equal_their_train_step(split):
    buffer = make_replay_buffer(split, 48, MODEL.history, seed=3, future=True)
    torch.manual_seed(0)
    model = make_model("small", MODEL)
    loss = make_bc_loss("authors_future", model)
    batch = buffer.sample()
    ours = loss(batch)["loss_bc"]
    ours.backward()
    grads = {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}
    model.zero_grad()
    oracle = their_loss(model(batch.copy())[keys.THETA_HAT], split, batch["index"])
    oracle.backward()
    assert torch.allclose(ours, oracle, rtol=1e-5)
    assert grads and all(torch.allclose(grads[n], p.grad, rtol=1e-4, atol=1e-6) for n, p in model.named_parameters() if n in grads)
    bc = make_bc_loss("bc", model)(batch)["loss_bc"]
    assert not torch.allclose(ours, bc)  # not the BC loss of the current decision


def test_a_window_at_the_last_step_adds_nothing_and_occupied_locations_get_gradient(split):
    buffer = make_replay_buffer(split, 64, MODEL.history, seed=1, future=True)
    batch = buffer.sample()
    model = make_model("small", MODEL)
    loss = make_bc_loss("authors_future", model)
    theta = model(batch.copy())[keys.THETA_HAT].detach().requires_grad_(True)

    class Fixed(torch.nn.Module):  # theta_hat as a leaf, so its gradient is seen per window
        in_keys, out_keys = model.in_keys, model.out_keys

        def forward(self, td):
            td.set(keys.THETA_HAT, theta)
            td.set(keys.LOGITS, theta[torch.arange(len(theta)), td[keys.OBJECT]].masked_fill(~td[keys.ACTION_MASK], -torch.inf))
            return td

    loss.model = Fixed()
    loss(batch)["loss_bc"].backward()
    last = batch[keys.STEP_INDEX] == split.horizon - 1
    assert last.any() and (~last).any()
    assert theta.grad[last].abs().sum() == 0
    occupied = ~batch[keys.ACTION_MASK] & ~last.unsqueeze(1)
    rows = theta.grad[torch.arange(len(theta)), batch[keys.OBJECT]]
    assert rows[occupied].abs().sum() > 0  # unmasked: the filled locations are pushed down too


def test_the_future_fields_are_the_episode_rows(split):
    index = torch.tensor([0, 3, 4, 5, 17, len(split) - 1])
    rest = episode_rest(split.flat, index, split.horizon)
    n = split.horizon
    for b, flat in enumerate(index.tolist()):
        p, e, s = flat // (split.num_episodes * n), flat // n % split.num_episodes, flat % n
        for k in range(n):
            assert bool(rest[keys.VALID][b, k]) == (s + k < n)
            t = min(s + k, n - 1)
            assert rest[keys.OBJECT][b, k] == split.transitions[keys.OBJECT][p, e, t]
            assert rest[keys.CORRECTION][b, k] == split.transitions[keys.CORRECTION][p, e, t]


def test_bad_uses_are_refused_before_any_work(split):
    with pytest.raises(ValueError, match="theta_hat"):
        make_bc_loss("authors_future", make_model("small", ModelConfig(head="no_prior", d_model=16, history=8)))
    with pytest.raises(KeyError, match="future=True"):
        make_bc_loss("authors_future", make_model("small", MODEL))(make_replay_buffer(split, 8, MODEL.history, seed=0).sample())
    with pytest.raises(ConfigError, match="micro_batch"):
        PretrainConfig(env="small", loss="authors_future", train=TrainConfig(micro_batch=16), optim=OptimConfig(batch_size=64))
    with pytest.raises(ConfigError, match="model.head=no_prior"):
        PretrainConfig(env="small", loss="authors_future", model=ModelConfig(head="no_prior"))
    assert PretrainConfig(env="small", loss="authors_future").variant == "authors_future"
    assert PretrainConfig(env="small", loss="authors_future", model=ModelConfig(history_padding="first_step")).variant == "first_step-authors_future"
    assert PretrainConfig(env="small").variant == ""
