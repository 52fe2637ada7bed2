"""The training options of the GPU path, checked on CPU against plain fp32 eager training of the same batch:
activation checkpointing (the same numbers), bf16 autocast (close, weights stay fp32), torch.compile (close),
and the training copy of the train split on a device (the same windows)."""

import copy
import dataclasses

import pytest
import torch

from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.data.sampler import make_replay_buffer
from blrhac_rl.errors import ConfigError
from blrhac_rl.modules.backbones import Block
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.objectives import make_bc_loss
from blrhac_rl.training import TrainConfig, train_step
from blrhac_rl.training.distributed import World
from blrhac_rl.training.pretrain import make_train_module
from parameters import assert_same_parameters

TINY = DatasetScale.of("tiny", train=(40, 4), others=(10, 2))
MODEL = ModelConfig(backbone="transformer", head="prior", history=10, d_model=32, num_layers=2, num_heads=2, dropout=0.1)


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    path = generate_dataset("small", TINY, 0, tmp_path_factory.mktemp("data") / "small", progress=False)
    return load_dataset(path)["train"]


def trained(split, steps: int = 3, model_cfg: ModelConfig = MODEL, block_calls: list | None = None, **train):
    """Parameters and per-step losses after ``steps`` AdamW steps on the same batches and dropout seeds;
    ``block_calls`` gets one entry per transformer block forward (a checkpointed block runs again in backward)."""
    torch.manual_seed(0)
    model = make_model("small", model_cfg)
    if block_calls is not None:
        for module in model.modules():
            if isinstance(module, Block):
                module.register_forward_pre_hook(lambda *_: block_calls.append(torch.is_grad_enabled()))
    loss = make_bc_loss("bc", make_train_module(model, TrainConfig(**train), World(), torch.device("cpu")))
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    buffer = make_replay_buffer(split, 32, MODEL.history, seed=0)
    losses = []
    for step in range(steps):
        torch.manual_seed(100 + step)
        cfg = TrainConfig(**train)
        out = train_step(loss, optimizer, buffer.sample(), grad_clip=1.0, autocast=cfg.autocast_dtype, micro_batch=cfg.micro_batch)
        losses.append(out["loss_bc"].item())
    return copy.deepcopy(model.state_dict()), losses


@pytest.fixture(scope="module")
def reference(split):
    return trained(split)


def test_activation_checkpointing_gives_the_same_numbers_with_dropout_on(split, reference):
    plain, checkpointed = [], []
    trained(split, steps=1, block_calls=plain)
    params, losses = trained(split, activation_checkpointing=True, block_calls=checkpointed)
    assert losses == reference[1]
    for name, value in reference[0].items():
        assert torch.equal(params[name], value), name
    # it took effect: each of the 2 blocks ran again in the backward pass of each of the 3 steps
    assert len(plain) == MODEL.num_layers and len(checkpointed) == 3 * 2 * MODEL.num_layers


def test_micro_batches_accumulate_the_whole_batch_step(split):
    """Chunks of 8 (and an uneven 12 + 12 + 8) of a 32-window batch: the same step as the whole batch (dropout off:
    the chunks draw their masks in another order), and the same reported means."""
    no_dropout = dataclasses.replace(MODEL, dropout=0.0, head_dropout=0.0)
    whole = trained(split, model_cfg=no_dropout)
    for micro in (8, 12):
        params, losses = trained(split, model_cfg=no_dropout, micro_batch=micro)
        assert losses == pytest.approx(whole[1], rel=1e-5)
        assert_same_parameters(params, whole[0], rtol=1e-5, atol=1e-6)


def test_bf16_autocast_stays_close_and_keeps_fp32_weights(split, reference):
    params, losses = trained(split, precision="bf16")
    assert all(v.dtype == torch.float32 for v in params.values() if v.is_floating_point())
    assert losses == pytest.approx(reference[1], rel=2e-2)
    assert losses != reference[1]  # bf16 really ran: the numbers are not the fp32 ones
    for name, value in reference[0].items():
        torch.testing.assert_close(params[name], value, rtol=0, atol=2e-2, msg=name)


@pytest.mark.cost(30)
def test_torch_compile_matches_eager(split):
    """Without dropout: compiled code draws its dropout masks from inductor's own generator. One block: inductor's
    compile time grows with the graph, and a second block adds nothing a first does not test."""
    no_dropout = dataclasses.replace(MODEL, dropout=0.0, head_dropout=0.0, num_layers=1)
    reference = trained(split, model_cfg=no_dropout)
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    params, losses = trained(split, model_cfg=no_dropout, compile=True)
    assert losses == pytest.approx(reference[1], rel=1e-4)
    assert_same_parameters(params, reference[0], rtol=1e-4, atol=1e-5)
    # it took effect: dynamo captured the network's frames as graphs (none without train.compile: eager)
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] >= 1


def test_a_storage_copied_to_a_device_gives_the_same_windows(split):
    on_disk = make_replay_buffer(split, 16, 10, seed=1)
    copied = make_replay_buffer(split, 16, 10, seed=1, device=torch.device("cpu"))
    assert not any(t.is_memmap() for t in copied.storage._storage.values() if hasattr(t, "is_memmap"))
    a, b = on_disk.sample(), copied.sample()
    assert (a.exclude("index") == b.exclude("index")).all()


def test_precision_outside_fp32_and_bf16_is_refused():
    with pytest.raises(ConfigError, match=r"train.precision: expected one of \['fp32', 'bf16'\], got 'fp16'"):
        TrainConfig(precision="fp16")
    with pytest.raises(ConfigError, match="train.compile: expected true or false"):
        TrainConfig(compile="yes")
