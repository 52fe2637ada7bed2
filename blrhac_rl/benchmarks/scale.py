"""Pretraining at the authors' model size on this CPU: the recipe vs a bare loop (samples/s, peak RSS, MFU), the
authors' code (issue 10's figures), and DDP over 2 gloo processes."""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

import torch
import torch.utils.benchmark as tb

from .common import RECIPES, logged_rate, measured

#: The authors' code (facebookresearch/blr-hac) at model=authors optim=authors on env large, measured on this kind
#: of machine (2 CPU cores) before issue 10 was filed, as its text reports it (stored here since 2026-12-15, commit
#: 0b1f55f): the reference the targets are ratios of. A stored figure, not measured by this benchmark.
AUTHORS_CODE = {
    "samples_per_s": 7.0, "peak_rss_gib": 22.5,
    "source": "stored: issue 10's figure for the authors' code on a 2-core machine of this kind, kept since 2026-12-15; not measured in this run",
}
#: Issue 10's targets at the authors' size on a 2-core CPU: 3x the authors' samples/s, 1/10 of their peak RSS,
#: 35% of this CPU's fp32 matmul rate.
SCALE_TARGETS = {"speedup_over_authors": 3.0, "peak_rss_mib": AUTHORS_CODE["peak_rss_gib"] * 1024 / 10, "mfu": 0.35}


def matmul_peak_gflops(n: int = 2048, seconds: float = 2.0) -> float:
    """This CPU's fp32 matmul rate (GFLOP/s) on an n x n product, at this process's thread count."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    timer = tb.Timer("a @ b", globals={"a": a, "b": b}, num_threads=torch.get_num_threads())
    return 2 * n**3 / timer.blocked_autorange(min_run_time=seconds).median / 1e9


#: the recipe run's model and batch (its config.json: model=authors optim=authors unless overridden), bare
_BARE_RUN = """
import json, resource, statistics, sys, time, torch
from torch.utils.flop_counter import FlopCounterMode
from blrhac_rl.benchmarks.bare import bare_step
from blrhac_rl.data import load_dataset
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.seeding import derive_seed
data, steps, record = sys.argv[1], int(sys.argv[2]), json.load(open(sys.argv[3]))
cfg, batch, seed = ModelConfig(**record["model"]), record["optim"]["batch_size"], record["seed"]
split = load_dataset(data)["train"]
torch.manual_seed(derive_seed(seed, "init", cfg.backbone, cfg.head))
model = make_model(record["env"]["name"], cfg)
with torch.no_grad(), FlopCounterMode(display=False) as flops:
    model(split.windows(torch.arange(batch), cfg.history, cross_episode=True))
forward_flops = flops.get_total_flops()
model.train()
opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
step = bare_step(split, model, opt, batch, cfg.history, seed)
times = []
for t in range(steps):
    start = time.perf_counter(); step(t); times.append(time.perf_counter() - start)
print(json.dumps({"samples_per_s": batch / statistics.median(times[1:]), "forward_flops": forward_flops, "batch": batch,
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def scale_benchmark(
    preset: str = "large", steps: int = 4, seed: int = 0, threads: int | None = None, micro_batch: int = 80,
    extra: tuple[str, ...] = (),
) -> dict:
    """Pretraining at the authors' size (``model=authors optim=authors``, batch 640) on this CPU, every figure
    from one run: the recipe (``train.micro_batch=80``: samples/s from its own step logs, its
    peak RSS and wall time for a ``steps``-step run, end-of-run scoring included), a bare PyTorch loop of the
    same model (samples/s, peak RSS), model FLOPs utilisation against a 2048^2 fp32 matmul measured here, the
    authors' code (issue 10's stored figures, :data:`AUTHORS_CODE`), and DDP over 2 gloo processes at the same global
    batch vs 1 process. ``extra``: more overrides of the recipe runs (the bare loop reads the model and batch the
    recipe ran, from its ``config.json``)."""
    threads = threads or os.cpu_count() or 1
    recipe = str(RECIPES / "pretrain.py")
    torch.set_num_threads(threads)
    peak = matmul_peak_gflops()
    out: dict = {"preset": preset, "steps": steps, "threads": threads, "micro_batch": micro_batch, "matmul_peak_gflops": peak,
                 "authors_code": AUTHORS_CODE, "targets": SCALE_TARGETS}
    common = [f"env={preset}", "model=authors", "optim=authors", "scale=quick", f"seed={seed}", f"train.max_steps={steps}",
              "train.log_interval=1", f"train.eval_interval={steps}", "train.patience=1000", "logger.backends=[csv]",
              "progress=false", "device=cpu", *extra]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "data"
        measured([sys.executable, "-c", f"from blrhac_rl.data import generate_dataset; "
                  f"generate_dataset({preset!r}, 'quick', {seed}, {str(data)!r}, progress=False)"], threads)
        ours = measured([sys.executable, recipe, *common, f"train.micro_batch={micro_batch}", f"data_dir={data}",
                         f"out_dir={tmp / 'ours'}"], threads)
        rate = logged_rate(tmp / "ours")
        batch = json.loads((tmp / "ours" / "config.json").read_text())["optim"]["batch_size"]
        out["batch_size"] = batch
        out["ours"] = {"samples_per_s": rate, "peak_rss_mib": ours["peak_rss_mib"], "wall_s": ours["wall_s"],
                       "fixed_s": ours["wall_s"] - steps * batch / rate}
        bare = json.loads(measured([sys.executable, "-c", _BARE_RUN, str(data), str(steps), str(tmp / "ours" / "config.json")],
                                   threads)["stdout"].strip().splitlines()[-1])
        out["bare"] = bare
        train_flops_per_sample = 3 * bare["forward_flops"] / batch
        out["model_gflops_per_sample"] = train_flops_per_sample / 1e9
        out["ours"]["mfu"] = rate * train_flops_per_sample / (peak * 1e9)
        out["bare"]["mfu"] = bare["samples_per_s"] * train_flops_per_sample / (peak * 1e9)
        out["speedup_over_authors"] = rate / AUTHORS_CODE["samples_per_s"]
        out["rss_over_authors"] = ours["peak_rss_mib"] / (AUTHORS_CODE["peak_rss_gib"] * 1024)
        out["ours_over_bare"] = rate / bare["samples_per_s"]
        torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2", recipe]
        ddp = measured([*torchrun, *common, f"train.micro_batch={micro_batch}", "score=false",
                        f"data_dir={data}", f"out_dir={tmp / 'ddp'}"], max(1, threads // 2))
        ddp_rate = logged_rate(tmp / "ddp")
        out["ddp"] = {"processes": 2, "threads_per_process": max(1, threads // 2), "samples_per_s": ddp_rate,
                      "peak_rss_mib_per_process": ddp["peak_rss_mib"],
                      "scaling_efficiency": ddp_rate / rate}
    out["met"] = {
        "speedup_over_authors": out["speedup_over_authors"] >= SCALE_TARGETS["speedup_over_authors"],
        "peak_rss": out["ours"]["peak_rss_mib"] <= SCALE_TARGETS["peak_rss_mib"],
        "mfu": out["ours"]["mfu"] >= SCALE_TARGETS["mfu"],
    }
    return out


def run(cfg) -> dict:
    return scale_benchmark(cfg.scale_preset, steps=cfg.scale_steps, micro_batch=cfg.scale_micro_batch,
                           extra=tuple(cfg.pretrain_overrides))


def format(result: dict) -> str:
    ours, bare, ddp, ref = result["ours"], result["bare"], result["ddp"], result["authors_code"]
    return "\n".join([
        f"authors-size pretraining ({result['preset']}, batch {result['batch_size']} in micro-batches of {result['micro_batch']}, {result['threads']} threads; "
        f"fp32 matmul peak {result['matmul_peak_gflops']:.0f} GFLOP/s, {result['model_gflops_per_sample']:.2f} GFLOP per sample)",
        "                      samples/s   peak RSS MiB    MFU",
        f"  ours (recipe)       {ours['samples_per_s']:>9.1f} {ours['peak_rss_mib']:>14,.0f} {100 * ours['mfu']:>5.0f}%"
        f"   wall {ours['wall_s']:.0f} s for {result['steps']} steps, fixed cost {ours['fixed_s']:.0f} s",
        f"  bare PyTorch loop   {bare['samples_per_s']:>9.1f} {bare['peak_rss_mib']:>14,.0f} {100 * bare['mfu']:>5.0f}%",
        f"  authors' code *     {ref['samples_per_s']:>9.1f} {ref['peak_rss_gib'] * 1024:>14,.0f}",
        f"  * {ref['source']}",
        f"  -> {result['speedup_over_authors']:.1f}x the authors' samples/s (target >= 3x), "
        f"{100 * result['rss_over_authors']:.1f}% of their memory (target <= 10%), MFU target >= 35%: met {result['met']}",
        f"  DDP, 2 gloo processes x {ddp['threads_per_process']} thread: {ddp['samples_per_s']:.1f} samples/s, "
        f"scaling efficiency {100 * ddp['scaling_efficiency']:.0f}% of 1 process x {result['threads']} threads",
    ])
