"""Behaviour-cloning pretraining of psi (paper Alg. 3): the factories, ``train_step`` / ``evaluate``, and the loop.

:func:`pretrain` reads like a pytorch/rl sota recipe: it wires :func:`make_dataset`,
:func:`~blrhac_rl.data.sampler.make_replay_buffer`,
:func:`make_model`, :func:`make_loss`, :func:`make_optimizer` and :func:`make_logger`, then runs
sample -> loss -> backward -> step -> evaluate -> checkpoint in plain sight. ``recipes/pretrain.py`` and the
studies (Table 1, the adaptation study, reproduce) all pretrain through it, so there is one loop.

Randomness is counter-based: the batch and the dropout masks of step ``t`` come from streams named by
(seed, t), so a run resumed from its ``last`` checkpoint replays exactly what the uninterrupted run would have
done. Under ``torchrun`` the same loop runs on every rank with the model under DDP
(:mod:`~blrhac_rl.training.distributed`): each rank takes its share of the global batch of (seed, t), draws
its dropout masks from (seed, t, rank), evaluates a share of the eval windows, and rank 0 alone writes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import LossModule

from .. import checks, keys
from ..checkpoint import load_checkpoint, load_model, model_signature, save_checkpoint
from ..data import Dataset, generate_dataset, load_dataset
from ..data.dataset import WINDOW_FIELDS, SplitData, shown_rack
from ..data.generate import expected_manifest
from ..errors import ConfigError, OutDirError
from ..jsonio import write_json
from ..locks import check_out_dir, hold_out_dir
from ..data.sampler import make_replay_buffer
from ..modules import set_activation_checkpointing
from ..modules.model import PreferenceModel
from ..modules.model import make_model as build_model
from ..objectives.bc import BC_LOSSES
from ..parallel import intra_op_threads
from ..presets import Preset
from ..progress import progress_bar
from ..seeding import derive_seed, generator, seed_device
from . import distributed
from .config import ExperimentConfig, LoggerConfig, PretrainConfig, TrainConfig
from .distributed import World
from .logger import Loggers, logged_config


# ---------------------------------------------------------------------------------------------- factories
def make_dataset(cfg: ExperimentConfig, data_dir: str | Path, preset: Preset, where: World = World()) -> Dataset:
    """The dataset of ``preset`` at ``cfg.scale`` / ``cfg.seed`` in ``data_dir``: generated when missing, reused when
    its manifest matches, refused (naming the field) when it was made with another preset, scale or seed.
    Under DDP rank 0 generates it while the others wait, then every rank opens it."""
    if where.is_main:
        check_out_dir(data_dir, "data_dir")
        generate_dataset(preset, cfg.scale, cfg.seed, data_dir, progress=cfg.progress)
    distributed.barrier(where)
    return load_dataset(data_dir, expected=expected_manifest(preset, cfg.scale, cfg.seed))


def make_model(cfg: ExperimentConfig, preset: Preset, device: torch.device) -> PreferenceModel:
    """psi for ``preset``, initialised from the seed stream named by its backbone and head."""
    torch.manual_seed(derive_seed(cfg.seed, "init", cfg.model.backbone, cfg.model.head))
    return build_model(preset, cfg.model).to(device)


def make_loss(cfg: PretrainConfig, model: PreferenceModel) -> LossModule:
    """The pretraining loss ``cfg.loss`` (a spec: its settings too) around ``model``."""
    return BC_LOSSES.build(cfg.loss, model)


def make_optimizer(cfg: ExperimentConfig, model: torch.nn.Module) -> torch.optim.Optimizer:
    """AdamW with the multi-tensor (``foreach``) update, which CPU tensors do not get by default: a third of
    the per-parameter loop of a tiny model's step, and the same numbers as the one-tensor loop."""
    return torch.optim.AdamW(model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay, foreach=True)


def make_logger(cfg: ExperimentConfig, log_dir: str | Path, run_name: str, where: World = World()) -> Loggers:
    """The run's loggers (wandb job type ``pretrain``, its whole config); under DDP only rank 0 logs (the others
    get none)."""
    logger_cfg = cfg.logger.role("pretrain") if where.is_main else LoggerConfig(backends=[])
    return Loggers(logger_cfg, log_dir, run_name, config=logged_config(cfg))


def make_train_module(model: PreferenceModel, train: TrainConfig, where: World, device: torch.device):
    """What the loss runs in training: ``model``'s network under DDP (several ranks) and ``torch.compile``
    (``train.compile``), with activation checkpointing as configured. Its parameters are ``model``'s, so the
    optimiser, the evaluation and the checkpoints use ``model`` itself."""
    set_activation_checkpointing(model, train.activation_checkpointing)
    if not (where.distributed or train.compile):
        return model
    net = distributed.wrap(model.module, where, device)
    if train.compile:
        net = torch.compile(net)
    return TensorDictModule(net, in_keys=model.in_keys, out_keys=model.out_keys)


def _plain(cfg) -> dict[str, Any]:
    """The config as JSON-able primitives (what wandb records)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


# ---------------------------------------------------------------------------------------------- the run's config
RUN_CONFIG = "config.json"
#: Pretraining fields that do not change the result: where things go and how progress is shown. ``data_dir``
#: is recorded by content instead (``data``, a digest of the dataset's file hashes), so a resume may read the
#: same data from another folder but never other data.
FREE_FIELDS = (
    "out_dir", "data_dir", "device", "progress", "workers", "threads", "logger", "resume", "score", "defaults", "hydra",
)
FREE_TRAIN_FIELDS = ("interrupt_after", "log_interval", "compile", "activation_checkpointing", "data_on_device")
#: The one result field a resume may change: raising it extends a finished or interrupted run.
EXTENSIBLE = "train.max_steps"


def run_config(cfg: PretrainConfig, world_size: int = 1) -> dict[str, Any]:
    """The result-relevant fields of ``cfg`` as JSON primitives (the preset in full, every population field), and
    the world size (ranks draw their own dropout masks, so it is part of the result)."""
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name not in FREE_FIELDS}
    fields["env"] = cfg.preset
    fields["world_size"] = world_size
    record = json.loads(json.dumps({k: _plain(v) if dataclasses.is_dataclass(v) else v for k, v in fields.items()}, default=str))
    for name in FREE_TRAIN_FIELDS:
        record["train"].pop(name, None)
    return record


def dataset_digest(dataset: Dataset) -> str:
    """One sha256 over the dataset's per-file hashes: the identity of its content."""
    return hashlib.sha256(json.dumps(dataset.manifest["files"], sort_keys=True).encode()).hexdigest()


def check_resume(out_dir: Path, record: dict[str, Any]) -> None:
    """Refuse to resume a run started with other result-relevant fields (all named); only ``train.max_steps`` may
    change. Called before any work."""
    path = out_dir / RUN_CONFIG
    if not path.is_file():
        raise ConfigError(
            f"resume: {out_dir} has last.pt but no {RUN_CONFIG} recording the config it was started with "
            "(made by an older blrhac-rl); start it again in another out_dir"
        )
    try:
        stored = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"resume: {path} is corrupted ({err})") from None
    stored = {k: v for k, v in stored.items() if k != "data"}
    diffs = [d for d in checks.differences(stored, record) if d[0] != EXTENSIBLE]
    if diffs:
        name, have, want = diffs[0]
        others = f" (also differs: {', '.join(d[0] for d in diffs[1:])})" if diffs[1:] else ""
        raise ConfigError(
            f"{name}: resume=true continues the run in {out_dir}, started with {have!r}, but got {want!r}{others}; "
            f"resume with the run's config (only {EXTENSIBLE} may change) or choose another out_dir"
        )


def record_run(out_dir: Path, record: dict[str, Any], dataset: Dataset, resuming: bool) -> None:
    """Write ``config.json`` (the config and the dataset's digest); a resume must read the same dataset."""
    digest = dataset_digest(dataset)
    path = out_dir / RUN_CONFIG
    if resuming:
        stored = json.loads(path.read_text()).get("data")
        if stored != digest:
            raise ConfigError(
                f"data_dir: the dataset at {dataset.path} is not the one the run in {out_dir} started with "
                "(its files differ); resume with that dataset or choose another out_dir"
            )
    _write_json(path, {**record, "data": digest})


# ---------------------------------------------------------------------------------------------- step / eval
def train_step(
    loss_module: LossModule,
    optimizer: torch.optim.Optimizer,
    batch: TensorDict,
    grad_clip: float,
    autocast: torch.dtype | None = None,
    micro_batch: int = 0,
) -> TensorDict:
    """One optimiser step on ``batch``; returns the loss module's detached outputs (means over the batch).

    ``autocast``: run the forward under that dtype (e.g. bf16). ``micro_batch``: accumulate the gradient over
    chunks of that many windows (each chunk's loss weighted by its share of the batch, so the step is the
    whole batch's), holding one chunk's activations at a time; under DDP the gradients are all-reduced once,
    after the last chunk."""
    size = batch.batch_size[0]
    chunks = batch.split(micro_batch) if 0 < micro_batch < size else [batch]
    ddp = next((m for m in loss_module.modules() if isinstance(m, torch.nn.parallel.DistributedDataParallel)), None)
    device_type = next(loss_module.parameters()).device.type
    optimizer.zero_grad(set_to_none=True)
    outs = []
    for i, chunk in enumerate(chunks):
        last = i == len(chunks) - 1
        with contextlib.nullcontext() if ddp is None or last else ddp.no_sync():
            with torch.autocast(device_type, dtype=autocast, enabled=autocast is not None):
                out = loss_module(chunk)
            weight = chunk.batch_size[0] / size
            (out["loss_bc"] * weight).backward()
        outs.append(out.detach() if len(chunks) == 1 else out.detach() * weight)
    if grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(loss_module.parameters(), grad_clip)
    optimizer.step()
    return outs[0] if len(outs) == 1 else torch.stack(outs).sum(0)


@torch.no_grad()
def evaluate(
    model, split: SplitData, index: torch.Tensor, history: int, device, batch_size: int = 1024, where: World = World(),
    padding: str = "left_pad",
) -> float:
    """Accuracy of the greedy (argmax) decision on fixed windows of ``split``, in chunks of ``batch_size``, the
    windows made as the model's training windows are (``padding``: ``ModelConfig.history_padding``); the
    model's mode is restored. Under DDP each rank scores every N-th window and the counts are summed."""
    was_training = model.training
    model.eval()
    mine = index[where.rank :: where.world_size]
    correct = torch.zeros((), dtype=torch.long, device=device)
    for start in range(0, len(mine), batch_size):
        batch = split.windows(mine[start : start + batch_size], history, padding == "left_pad", padding).to(device)
        logits = model(batch)[keys.LOGITS]
        correct += (logits.argmax(-1) == batch[keys.CORRECTION]).sum()
    model.train(was_training)
    return int(distributed.all_sum(correct, where)) / len(index)


def eval_indices(split: SplitData, cfg: ExperimentConfig) -> torch.Tensor:
    """The fixed eval-split decisions scored at every evaluation (the same for every run of one seed)."""
    return torch.randperm(len(split), generator=generator(cfg.seed, "eval_windows"))[: cfg.train.eval_windows]


@dataclass
class TrainState:
    """Where a run is: what ``last.pt`` stores beside the weights, so a resumed run continues exactly."""

    step: int = 0
    best: float = -1.0  #: best eval accuracy so far
    since_best: int = 0  #: evaluations since it improved
    elapsed: float = 0.0  #: training seconds before this process

    def record(self, accuracy: float) -> bool:
        """Count one evaluation; True when it is a new best."""
        improved = accuracy > self.best
        self.best, self.since_best = (accuracy, 0) if improved else (self.best, self.since_best + 1)
        return improved

    def save(self, path: Path, signature: dict, model, optimizer, elapsed: float) -> None:
        extra = {"since_best": self.since_best, "elapsed": elapsed}
        save_checkpoint(path, {"signature": signature, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                               "step": self.step, "best": self.best, "extra": extra})

    @classmethod
    def load(cls, path: Path, signature: dict, model, optimizer, loss: str | None = None) -> "TrainState":
        state = load_checkpoint(path, expected_signature=signature, loss=loss)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        return cls(state["step"], state["best"], state["extra"]["since_best"], state["extra"]["elapsed"])


# ---------------------------------------------------------------------------------------------- the loop
#: Scores the best model after training: (model, dataset) -> (result rows, metrics to log). The studies pass the
#: zero-shot evaluation (``evaluation.zero_shot.zero_shot_scorer``); training itself knows no test protocol.
Scorer = Callable[[PreferenceModel, Dataset], "tuple[list[dict], dict[str, float]]"]


def pretrain(cfg: PretrainConfig, score: Scorer | None = None) -> dict[str, Any]:
    """Train psi by behaviour cloning; writes ``best.pt``, ``last.pt`` and ``metrics.json`` into ``cfg.out_dir``.

    With ``score``, the best checkpoint is scored at the end and its rows go into ``metrics.json`` as
    ``zero_shot``. The run holds ``out_dir``'s lock throughout (a second run on it is refused) and records its
    result-relevant config in ``config.json`` at the first start; ``resume=true`` refuses any other config
    (naming the fields) except a changed ``train.max_steps``, and refuses other data.

    Under ``torchrun`` every rank calls this: it joins the process group (gloo on CPU, nccl on CUDA), rank 0
    holds the lock and writes, and the others return ``{"rank": r}`` when training ends."""
    where = distributed.world()
    where.share(cfg.optim.batch_size)
    with intra_op_threads(cfg.job_threads):
        if not where.is_main:
            return _pretrain(cfg, score, where)
        check_out_dir(cfg.data_dir, "data_dir")
        with hold_out_dir(cfg.out_dir):
            return _pretrain(cfg, score, where)


def _pretrain(cfg: PretrainConfig, score: Scorer | None, where: World) -> dict[str, Any]:
    preset, out_dir = cfg.preset, Path(cfg.out_dir)
    device = distributed.device_for(cfg.torch_device, where)
    last_path = out_dir / "last.pt"
    if where.is_main and not cfg.resume and any(out_dir.glob("*.pt")):
        raise OutDirError(
            f"out_dir: {out_dir} already holds checkpoints; pass resume=true to continue it or choose another out_dir"
        )
    resuming = cfg.resume and last_path.exists()
    record = run_config(cfg, where.world_size)
    if resuming:
        check_resume(out_dir, record)
    signature = model_signature(preset, cfg.model, cfg.loss)
    started = distributed.start(where, device)
    try:
        return _train(cfg, score, where, device, record, resuming, signature)
    finally:
        distributed.stop(started)


def _train(cfg, score, where: World, device, record, resuming: bool, signature: dict) -> dict[str, Any]:
    preset, out_dir = cfg.preset, Path(cfg.out_dir)
    best_path, last_path = out_dir / "best.pt", out_dir / "last.pt"
    k, patience = cfg.model.history, cfg.train.patience
    dataset = make_dataset(cfg, cfg.data_dir, preset, where)
    train_split = shown_rack(dataset["train"], cfg.model.rack)
    buffer = make_replay_buffer(
        train_split, cfg.optim.batch_size, k, cfg.seed, cfg.model.cross_episode, where.rank, where.world_size,
        data_device(train_split, device, cfg.train), cfg.model.history_padding,
        getattr(BC_LOSSES[cfg.loss], "reads_future", False),
    )
    eval_split, eval_index = shown_rack(dataset["eval"], cfg.model.rack), eval_indices(dataset["eval"], cfg)
    model = make_model(cfg, preset, device)
    loss_module = make_loss(cfg, make_train_module(model, cfg.train, where, device))
    optimizer = make_optimizer(cfg, model)
    state = TrainState.load(last_path, signature, model, optimizer, cfg.loss) if resuming else TrainState()
    if state.step > cfg.train.max_steps:
        raise ConfigError(
            f"train.max_steps: expected at least {state.step}, the step the run in {out_dir} already reached, "
            f"got {cfg.train.max_steps}"
        )
    if where.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        record_run(out_dir, record, dataset, resuming)
    buffer.sampler.set_step(state.step)  # the batch of step t depends on (seed, t) only: resume is exact
    run_name = cfg.run_name
    logger = make_logger(cfg, out_dir, run_name, where)
    save = where.is_main

    model.train()
    start = time.perf_counter() - state.elapsed
    bar = progress_bar(cfg.progress and save, total=cfg.train.max_steps, initial=state.step, desc=run_name, unit="step")
    logged_at = (time.perf_counter(), state.step)  #: (time, step) of the last train/ log: samples/s in between
    while state.step < cfg.train.max_steps and state.since_best < patience:
        batch = buffer.sample().to(device, non_blocking=True)
        seed_device(dropout_seed(cfg.seed, state.step, where), device)
        out = train_step(loss_module, optimizer, batch, cfg.optim.grad_clip, cfg.train.autocast_dtype, cfg.train.micro_batch)
        state.step += 1
        bar.update(1)
        if state.step % cfg.train.log_interval == 0:
            metrics = train_metrics(out, where)
            now, steps = time.perf_counter(), state.step - logged_at[1]
            rate = steps * cfg.optim.batch_size / (now - logged_at[0])
            logged_at = (now, state.step)
            logger.log_metrics({**metrics, "time/samples_per_s": rate}, state.step)
        if state.step % cfg.train.eval_interval == 0 or state.step == cfg.train.max_steps:
            accuracy = evaluate(model, eval_split, eval_index, k, device, cfg.train.eval_batch, where, cfg.model.history_padding)
            improved = state.record(accuracy)
            now = time.perf_counter() - start
            logger.log_metrics({"eval/accuracy": accuracy, "eval/best_accuracy": state.best, "time/train_s": now}, state.step)
            bar.set_postfix(eval_acc=f"{accuracy:.3f}", best=f"{state.best:.3f}")
            if improved and save:
                save_checkpoint(best_path, {"signature": signature, "model": model.state_dict(), "step": state.step})
            if save:
                state.save(last_path, signature, model, optimizer, now)
        interrupted = cfg.train.interrupt_after and cfg.train.interrupt_after <= state.step < cfg.train.max_steps
        if interrupted and state.since_best < patience:
            bar.close()
            logger.close()
            return {"interrupted_at": state.step}
    bar.close()
    if not where.is_main:
        logger.close()
        return {"rank": where.rank, "steps": state.step}

    rows = []
    if score is not None:
        rows, metrics = score(load_model(best_path, preset, cfg.model, device, loss=cfg.loss), dataset)
        logger.log_metrics(metrics, state.step)
    logger.close()
    result = {
        "signature": signature,
        "steps": state.step,
        "best_eval_accuracy": state.best,
        "stopped_early": state.since_best >= patience,
        "train_seconds": time.perf_counter() - start,
        "world_size": where.world_size,
        "threads": torch.get_num_threads(),
        "zero_shot": rows,
    }
    _write_json(out_dir / "metrics.json", result)
    return result


def train_metrics(out: TensorDict, where: World) -> dict[str, float]:
    """Everything the loss returned, averaged over the ranks, as ``train/<name>`` (``loss_bc``, what is minimised,
    as ``train/loss``), so two losses' runs chart side by side (``train/nll``: BC's cross-entropy under either)."""
    names = list(out.keys())
    values = (distributed.all_sum(torch.stack([out[name].float() for name in names]), where) / where.world_size).tolist()
    return {("train/loss" if name == "loss_bc" else f"train/{name}"): value for name, value in zip(names, values)}


def dropout_seed(seed: int, step: int, where: World) -> int:
    """The dropout stream of step ``step``: (seed, step) in one process, (seed, step, rank) under DDP, so the
    ranks' shares draw independent masks."""
    if where.distributed:
        return derive_seed(seed, "dropout", step, where.rank)
    return derive_seed(seed, "dropout", step)


def data_device(split: SplitData, device: torch.device, train: TrainConfig) -> torch.device | None:
    """Where the train split's window fields live: the GPU when training there, ``train.data_on_device`` is set
    and they fit in half of its free memory (the paper-scale ``large`` split is ~1.5 GB); otherwise the CPU's
    memory-mapped files (None)."""
    if device.type != "cuda" or not train.data_on_device:
        return None
    need = sum(t.numel() * t.element_size() for t in split.flat.select(*WINDOW_FIELDS).values())
    free, _ = torch.cuda.mem_get_info(device)
    return device if need <= free // 2 else None


def _write_json(path: Path, data: dict) -> None:
    write_json(path, data, indent=2)
