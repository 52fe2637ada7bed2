"""The bare PyTorch loop the recipe's step is compared with: every field a plain in-RAM tensor, windows by index
arithmetic, the network through its plain-tensor forward, ``F.cross_entropy``.

``python -m blrhac_rl.benchmarks.bare DATA RUN_DIR THREADS`` repeats a finished ``recipes/pretrain.py`` run of
``RUN_DIR`` this way (its ``config.json``: model, optimiser, batch, seed, eval cadence; its ``metrics.json``: the
steps it took) on the dataset ``DATA`` with ``THREADS`` intra-op threads (``default``: this fresh process's
own), and prints its samples/s as one JSON line.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from .. import keys
from ..data import load_dataset
from ..modules.model import ModelConfig, make_model
from ..seeding import derive_seed, generator
from ..training.config import OptimConfig, TrainConfig

_FIELDS = (keys.OBJECT, keys.CORRECTION, keys.RACK, keys.REMAINING)


def _plain_fields(split) -> dict:
    return {key: torch.as_tensor(split.flat.get(key)).long().clone() for key in _FIELDS}


def _inputs(flat: dict, index: torch.Tensor, offsets: torch.Tensor, n_block: int, places) -> tuple:
    """The plain-tensor forward's arguments for the windows ending at ``index`` (``places``: the preset's, which
    read the vacancy mask off the rack)."""
    pos = index.unsqueeze(1) - offsets
    valid = pos >= (index // n_block * n_block).unsqueeze(1)
    pos = torch.where(valid, pos, index.unsqueeze(1))
    h_obj = flat[keys.OBJECT][pos].masked_fill(~valid, -1)
    h_corr = flat[keys.CORRECTION][pos].masked_fill(~valid, -1)
    h_corr[:, -1] = -1
    h_rack = flat[keys.RACK][pos].masked_fill(~valid.unsqueeze(-1), 0)
    h_rem = flat[keys.REMAINING][pos].masked_fill(~valid.unsqueeze(-1), 0)
    rack = flat[keys.RACK][index]
    return h_obj, h_corr, h_rack, h_rem, valid, flat[keys.OBJECT][index], places.vacant(rack), rack, flat[keys.REMAINING][index]


def bare_step(split, model, optimizer, batch_size: int, k: int, seed: int, grad_clip: float = 0.0):
    """The training step a PyTorch user would write: every field already a plain in-RAM tensor, windows by the
    same index arithmetic, the same network through its plain-tensor forward, ``F.cross_entropy``;
    ``grad_clip > 0`` clips the gradient norm as the recipe's step does (0: no clipping)."""
    flat = _plain_fields(split)
    n_block = split.horizon * split.num_episodes
    offsets = torch.arange(k - 1, -1, -1)

    def step(t: int) -> None:
        index = torch.randint(len(split), (batch_size,), generator=generator(seed, "batch", t))
        logits, _ = model.module(*_inputs(flat, index, offsets, n_block, model.places))
        nll = F.cross_entropy(logits.masked_fill(torch.isinf(logits), -1e9), flat[keys.CORRECTION][index])
        optimizer.zero_grad(set_to_none=True)
        nll.backward()
        if grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        optimizer.step()

    return step


def bare_eval(split, model, index: torch.Tensor, k: int, batch_size: int):
    """The evaluation a PyTorch user would write: greedy accuracy on the fixed windows ``index`` of ``split``, in
    chunks of ``batch_size``, from plain in-RAM tensors; the model goes back to training mode."""
    flat = _plain_fields(split)
    n_block = split.horizon * split.num_episodes
    offsets = torch.arange(k - 1, -1, -1)

    def evaluate() -> float:
        model.eval()
        correct = 0
        with torch.no_grad():
            for start in range(0, len(index), batch_size):
                chunk = index[start : start + batch_size]
                logits, _ = model.module(*_inputs(flat, chunk, offsets, n_block, model.places))
                correct += int((logits.argmax(-1) == flat[keys.CORRECTION][chunk]).sum())
        model.train()
        return correct / len(index)

    return evaluate


def repeat_run(data: str | Path, run_dir: str | Path, threads: int | None = None) -> dict:
    """The recipe run in ``run_dir`` as a bare loop: the same model, initialisation, optimiser, batch, steps and
    evaluations (every ``train.eval_interval`` steps and at the last, on the same ``train.eval_windows``
    windows of the eval split); samples/s over the whole loop, as the recipe's ``train_seconds`` counts it."""
    if threads is not None:
        torch.set_num_threads(threads)
    run_dir = Path(run_dir)
    record = json.loads((run_dir / "config.json").read_text())
    steps = json.loads((run_dir / "metrics.json").read_text())["steps"]
    model_cfg, optim = ModelConfig(**record["model"]), OptimConfig(**record["optim"])
    train, seed, k = TrainConfig(**record["train"]), record["seed"], model_cfg.history
    dataset = load_dataset(data)
    torch.manual_seed(derive_seed(seed, "init", model_cfg.backbone, model_cfg.head))
    model = make_model(record["env"]["name"], model_cfg)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=optim.lr, weight_decay=optim.weight_decay, foreach=True)
    step = bare_step(dataset["train"], model, opt, optim.batch_size, k, seed, optim.grad_clip)
    eval_split = dataset["eval"]
    index = torch.randperm(len(eval_split), generator=generator(seed, "eval_windows"))[: train.eval_windows]
    evaluate = bare_eval(eval_split, model, index, k, train.eval_batch)
    start = time.perf_counter()
    for t in range(steps):
        step(t)
        if (t + 1) % train.eval_interval == 0 or t + 1 == steps:
            evaluate()
    seconds = time.perf_counter() - start
    return {"samples_per_s": steps * optim.batch_size / seconds, "seconds": seconds, "steps": steps,
            "threads": torch.get_num_threads()}


if __name__ == "__main__":
    data, run_dir, threads = sys.argv[1:4]
    print(json.dumps(repeat_run(data, run_dir, None if threads == "default" else int(threads))))
