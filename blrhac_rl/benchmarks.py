"""Speed and memory figures (the targets live here, not in timed tests); ``recipes/benchmark.py`` prints them.

Every figure is measured in the calling process run, so ratios compare numbers taken on the same machine
at the same time.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import torch.utils.benchmark as tb
from tensordict import TensorDict

from . import keys
from .envs.runner import run_episode
from .envs.torchrl_env import ExpertPolicy, SurfaceRearrangementEnv
from .presets import load_preset
from .seeding import derive_seed, generator
from .timing import latency_us


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def torchrl_steps_per_second(preset: str, batch_size: int = 8192, min_seconds: float = 2.0, seed: int = 0) -> float:
    """Env steps/s of batched generation: the expert acting through the TorchRL env, reset + N steps."""
    env = SurfaceRearrangementEnv(preset, batch_size=batch_size, seed=seed, persist_preference=False)
    expert = ExpertPolicy(env)
    n = env.preset.horizon
    steps, start = 0, time.perf_counter()
    while True:
        run_episode(env, expert)
        steps += batch_size * n
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return steps / elapsed


def gym_steps_per_second(preset: str, min_seconds: float = 2.0, seed: int = 0) -> float:
    """Env steps/s of the Gymnasium env in the plain Python loop a user would write (legal random actions)."""
    import gymnasium

    env = gymnasium.make("blrhac_rl/SurfaceRearrangement-v0", preset=preset)
    rng = np.random.default_rng(seed)
    steps, start = 0, time.perf_counter()
    obs, _ = env.reset(seed=seed)
    while True:
        for _ in range(1000):
            action = int(rng.choice(np.flatnonzero(obs[keys.ACTION_MASK])))
            obs, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                obs, _ = env.reset()
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return steps / elapsed


def paper_generation(preset: str = "large", seed: int = 0) -> dict:
    """Wall time and peak RSS of generating the paper-scale dataset of ``preset`` in a fresh process."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "data"
        code = (
            "import resource, sys, time, json\n"
            "from blrhac_rl.data import generate_dataset\n"
            "t = time.perf_counter()\n"
            f"generate_dataset({preset!r}, 'paper', {seed}, {str(out)!r}, progress=False)\n"
            "wall = time.perf_counter() - t\n"
            "print(json.dumps({'wall_s': wall, 'peak_rss_mib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))\n"
        )
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        result["transitions"] = sum(
            c["transitions"] for c in json.loads((out / "manifest.json").read_text())["counts"].values()
        )
        result["disk_mib"] = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 2**20
        return result


def env_benchmark(presets=("small", "medium", "large"), batch_size: int = 8192, seconds: float = 2.0) -> dict:
    """TorchRL vs Gymnasium env throughput per preset, and their ratio."""
    rows = {}
    for name in presets:
        load_preset(name)
        torchrl_rate = torchrl_steps_per_second(name, batch_size, seconds)
        gym_rate = gym_steps_per_second(name, seconds)
        rows[name] = {
            "torchrl_steps_per_s": torchrl_rate,
            "gym_steps_per_s": gym_rate,
            "ratio": torchrl_rate / gym_rate,
            "batch_size": batch_size,
            "peak_rss_mib": peak_rss_mib(),
        }
    return rows


def write_json(results: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(results, indent=2))
    os.replace(tmp, path)
    return path


def machine() -> dict:
    return {
        "cpus": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "cuda": torch.cuda.is_available(),
        "python": sys.version.split()[0],
    }


def _latency(fn, warmup: int, repeats: int, no_grad: bool = False) -> dict:
    """:func:`blrhac_rl.timing.latency_us` under the benchmark's key names."""
    lat = latency_us(fn, warmup=warmup, repeats=repeats, no_grad=no_grad)
    return {"median_us": lat["median"], "p99_us": lat["p99"]}


def training_benchmark(
    preset: str = "small",
    backbones=("shallow_linear", "deep_linear", "mlp", "transformer"),
    steps: int = 20,
    batch_size: int = 128,
    seed: int = 0,
    rounds: int = 15,
) -> dict:
    """Training samples/s per backbone (quick config), our data path (replay buffer + window sampler) vs a bare
    in-RAM PyTorch loop, and batch-1 decision latency. Data come from a real quick dataset generated into a temp
    dir; the two sides alternate step by step for ``steps * rounds`` steps each and report batch / median step time."""
    from .data import generate_dataset, load_dataset
    from .data.sampler import make_replay_buffer
    from .modules.model import ModelConfig, make_model
    from .objectives import make_bc_loss

    out: dict = {"preset": preset, "batch_size": batch_size, "steps_per_round": steps, "rounds": rounds, "backbones": {}}
    with tempfile.TemporaryDirectory() as tmp:
        split = load_dataset(generate_dataset(preset, "quick", seed, Path(tmp) / "data", progress=False))["train"]
        for backbone in backbones:
            cfg = ModelConfig(backbone=backbone, head="prior")
            k = cfg.history
            torch.manual_seed(derive_seed(seed, "init", backbone, "prior"))
            model = make_model(preset, cfg)
            loss = make_bc_loss("bc", model)
            opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)

            replay_buffer = make_replay_buffer(split, batch_size, k, seed)

            def ours(step: int) -> None:
                replay_buffer.sampler.set_step(step)
                batch = replay_buffer.sample()
                out_td = loss(batch)
                opt.zero_grad(set_to_none=True)
                out_td["loss_bc"].backward()
                opt.step()

            bare = bare_step(split, model, opt, batch_size, k, seed)

            # Steps alternate between the two sides and each side's rate is batch / its median step time: a burst of
            # load on a shared machine then costs both sides a few steps, not one side a whole block.
            times = {"ours": [], "bare": []}
            ours(0)
            bare(0)
            for step in range(1, steps * rounds + 1):
                for name, fn in (("ours", ours), ("bare", bare)) if step % 2 else (("bare", bare), ("ours", ours)):
                    start = time.perf_counter()
                    fn(step)
                    times[name].append(time.perf_counter() - start)
            rates = {name: batch_size / statistics.median(values) for name, values in times.items()}

            model.eval()
            window = split.windows(torch.tensor([len(split) // 2]), k, cross_episode=True)
            out["backbones"][backbone] = {
                "train_samples_per_s": rates["ours"],
                "bare_samples_per_s": rates["bare"],
                "data_path_overhead": rates["bare"] / rates["ours"] - 1.0,
                "decision_latency": _latency(lambda: model(window.clone()), warmup=10, repeats=200, no_grad=True),
            }
    return out


def bare_step(split, model, optimizer, batch_size: int, k: int, seed: int):
    """The training step a PyTorch user would write: every field already a plain in-RAM tensor, windows by the
    same index arithmetic, the same network through its plain-tensor forward, ``F.cross_entropy``."""
    flat = {key: torch.as_tensor(split.flat.get(key)).long().clone() for key in
            (keys.OBJECT, keys.CORRECTION, keys.RACK, keys.REMAINING)}
    n_block = split.horizon * split.num_episodes
    offsets = torch.arange(k - 1, -1, -1)

    def step(t: int) -> None:
        index = torch.randint(len(split), (batch_size,), generator=generator(seed, "batch", t))
        pos = index.unsqueeze(1) - offsets
        valid = pos >= (index // n_block * n_block).unsqueeze(1)
        pos = torch.where(valid, pos, index.unsqueeze(1))
        h_obj = flat[keys.OBJECT][pos].masked_fill(~valid, -1)
        h_corr = flat[keys.CORRECTION][pos].masked_fill(~valid, -1)
        h_corr[:, -1] = -1
        h_rack = flat[keys.RACK][pos].masked_fill(~valid.unsqueeze(-1), 0)
        h_rem = flat[keys.REMAINING][pos].masked_fill(~valid.unsqueeze(-1), 0)
        rack = flat[keys.RACK][index]
        logits, _ = model.module(
            h_obj, h_corr, h_rack, h_rem, valid, flat[keys.OBJECT][index], rack == 0, rack, flat[keys.REMAINING][index],
        )
        nll = F.cross_entropy(logits.masked_fill(torch.isinf(logits), -1e9), flat[keys.CORRECTION][index])
        optimizer.zero_grad(set_to_none=True)
        nll.backward()
        optimizer.step()

    return step


def zero_shot_wall_time(env: str = "small", seed: int = 0) -> dict:
    """Wall time of ``recipes/zero_shot.py env=<env> scale=quick`` from scratch, in a fresh process."""
    recipe = Path(__file__).resolve().parent.parent / "recipes" / "zero_shot.py"
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, str(recipe), f"env={env}", "scale=quick", f"seed={seed}", f"out_dir={tmp}/zs",
             "progress=false", "logger.backends=[csv]"],
            check=True, capture_output=True, text=True,
        )
        return {"env": env, "wall_s": time.perf_counter() - start}


def bilinear_decision_latency(preset: str = "large", repeats: int = 2000, seed: int = 0) -> dict:
    """Batch-1 decision of the bilinear theta-policy alone (no psi): logits = theta_hat[a_h], mask, argmax."""
    from .modules.bilinear import BilinearPolicy

    p = load_preset(preset)
    policy = BilinearPolicy(generator=generator(seed, "benchmark", "ties"))
    td = TensorDict(
        {
            keys.THETA_HAT: torch.randn(1, p.num_objects, p.num_locations),
            keys.OBJECT: torch.tensor([3]),
            keys.ACTION_MASK: torch.rand(1, p.num_locations) > 0.3,
        },
        batch_size=[1],
    )
    return {"preset": preset, **_latency(lambda: policy(td), warmup=100, repeats=repeats)}


def adaptation_benchmark(preset: str = "large", people: int = 100, ot_people: int = 20, episodes: int = 10, seed: int = 0) -> dict:
    """BLR-HAC vs the Online Transformer on one warm machine: decision latency after the warm-up (BLR-HAC: the
    bilinear policy alone), update wall time (batch 1, same run), and batched adaptation throughput
    (person-steps/s) through the TorchRL env.

    psi is a transformer/prior model of the default (quick) size, freshly initialised: costs depend on its size,
    not on what it learned. Updates are timed after a warm-up + ``episodes`` episodes with one person; the
    Online Transformer's update is its 5 SGD steps on the person's last K decisions (the authors' protocol).
    Its throughput is measured twice, with the copies' attention fused (PyTorch's kernel, which vmap runs as a
    loop over people: the code before this benchmark's change) and unfused (batched matmuls, the default)."""
    from .agents.blrhac import BLRHACAgent
    from .agents.linear import LinearAgent
    from .agents.online_transformer import OnlineTransformerAgent
    from .studies.accounting import play
    from .evaluation.adaptation import Protocol, run_protocol
    from .modules.model import ModelConfig, make_model
    from .population import make_population

    p = load_preset(preset)
    population = make_population(p, seed)
    torch.manual_seed(derive_seed(seed, "init", "transformer", "prior"))
    model = make_model(p, ModelConfig(backbone="transformer", head="prior"))
    out = {"preset": preset}

    env = SurfaceRearrangementEnv(p, batch_size=1, seed=seed, split="test", population=population)
    theta = population["test"].theta[:1]
    timings, decisions = {}, {}
    for name, agent in (
        ("blrhac", BLRHACAgent(model, 1, update="perceptron", lr=1.0, schedule="warm_start", seed=seed)),
        ("online_transformer", OnlineTransformerAgent(model, 1, lr=1e-2, sgd_steps=5, batch_windows=0, seed=seed)),
    ):
        agent.begin()
        play(agent, env, theta, 1 + episodes)
        obs = env.reset(TensorDict({keys.THETA: theta}, batch_size=env.batch_size)).exclude(keys.THETA)
        stepped = env.step(agent.act(obs.clone()))
        decisions[name] = _latency(lambda: agent.act(obs.clone()), warmup=5, repeats=200 if name == "blrhac" else 50)
        update = agent.cost_calls(obs, stepped)["update"]
        timings[name] = _latency(update, warmup=1, repeats=3 if agent.heavy_update else 500)
    out["decision_latency_after_warmup"] = decisions
    out["update_latency"] = timings
    out["update_ratio_online_transformer_over_blrhac"] = (
        timings["online_transformer"]["median_us"] / timings["blrhac"]["median_us"]
    )

    def ot(fused: bool):
        agent = OnlineTransformerAgent(model, ot_people, lr=1e-2, sgd_steps=5, seed=seed)
        for module in agent.models.model.modules():
            if hasattr(module, "fused"):
                module.fused = fused
        return agent

    protocol = Protocol("stationary", episodes=episodes, switch_after=1)
    throughput = {}
    for name, make, n in (
        ("linear", lambda: LinearAgent(p, people, update="perceptron", lr=1.0, seed=seed), people),
        ("blrhac", lambda: BLRHACAgent(model, people, update="perceptron", lr=1.0, seed=seed), people),
        ("online_transformer_fused_attention", lambda: ot(True), ot_people),
        ("online_transformer", lambda: ot(False), ot_people),
    ):
        agent = make()
        start = time.perf_counter()
        run_protocol(agent, population, "test", protocol, seed=seed, num_people=n)
        throughput[name] = n * protocol.total_episodes * p.horizon / (time.perf_counter() - start)
    out["person_steps_per_s"] = throughput
    out["online_transformer_speedup_unfused_over_fused"] = (
        throughput["online_transformer"] / throughput["online_transformer_fused_attention"]
    )
    out["people"] = {"linear": people, "blrhac": people, "online_transformer": ot_people}
    return out


#: The authors' code (facebookresearch/blr-hac) at model=authors optim=authors on env large, measured on this kind
#: of machine (2 CPU cores), as issue 10 reports it: the reference the targets are ratios of.
AUTHORS_CODE = {"samples_per_s": 7.0, "peak_rss_gib": 22.5}
#: Issue 10's targets at the authors' size on a 2-core CPU: 3x the authors' samples/s, 1/10 of their peak RSS,
#: 35% of this CPU's fp32 matmul rate.
SCALE_TARGETS = {"speedup_over_authors": 3.0, "peak_rss_mib": AUTHORS_CODE["peak_rss_gib"] * 1024 / 10, "mfu": 0.35}


def matmul_peak_gflops(n: int = 2048, seconds: float = 2.0) -> float:
    """This CPU's fp32 matmul rate (GFLOP/s) on an n x n product, at this process's thread count."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    timer = tb.Timer("a @ b", globals={"a": a, "b": b}, num_threads=torch.get_num_threads())
    return 2 * n**3 / timer.blocked_autorange(min_run_time=seconds).median / 1e9


def _measured(cmd: list[str], threads: int, cwd: Path | None = None) -> dict:
    """Run ``cmd`` in a fresh process with ``threads`` threads: its exit status, wall time and peak RSS (of the
    largest process it started, e.g. a torchrun worker)."""
    code = (
        "import json, resource, subprocess, sys, time\n"
        "t = time.perf_counter()\n"
        "r = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
        "sys.stderr.write(r.stderr[-4000:] if r.returncode else '')\n"
        "print(json.dumps({'rc': r.returncode, 'wall_s': time.perf_counter() - t, 'stdout': r.stdout[-2000:],\n"
        "                  'peak_rss_mib': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))\n"
    )
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "WANDB_MODE": "offline"}
    proc = subprocess.run([sys.executable, "-c", code, *cmd], capture_output=True, text=True, env=env, cwd=cwd)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if result["rc"]:
        raise RuntimeError(f"{' '.join(cmd[:4])} ... failed:\n{proc.stderr}")
    return result


def _logged_rate(out_dir: Path) -> float:
    """Median ``time/samples_per_s`` over the run's logged steps after the first (which pays the warm-up)."""
    (csv,) = out_dir.glob("*/scalars/time/samples_per_s.csv")
    values = [float(line.split(",")[1]) for line in csv.read_text().split()[1:]]
    return statistics.median(values)


_BARE_RUN = """
import json, resource, statistics, sys, time, torch
from torch.utils.flop_counter import FlopCounterMode
from blrhac_rl.benchmarks import bare_step
from blrhac_rl.data import load_dataset
from blrhac_rl.modules.model import AUTHORS, make_model
from blrhac_rl.seeding import derive_seed
data, steps, batch, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
split = load_dataset(data)["train"]
torch.manual_seed(derive_seed(seed, "init", AUTHORS.backbone, AUTHORS.head))
model = make_model(sys.argv[5], AUTHORS)
with torch.no_grad(), FlopCounterMode(display=False) as flops:
    model(split.windows(torch.arange(batch), AUTHORS.history, cross_episode=True))
forward_flops = flops.get_total_flops()
model.train()
opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
step = bare_step(split, model, opt, batch, AUTHORS.history, seed)
times = []
for t in range(steps):
    start = time.perf_counter(); step(t); times.append(time.perf_counter() - start)
print(json.dumps({"samples_per_s": batch / statistics.median(times[1:]), "forward_flops": forward_flops,
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def scale_benchmark(
    preset: str = "large", steps: int = 4, seed: int = 0, threads: int | None = None, micro_batch: int = 80
) -> dict:
    """Pretraining at the authors' size (``model=authors optim=authors``, batch 640) on this CPU, every figure
    from one run: the recipe (``train.micro_batch=80``: samples/s from its own step logs, its
    peak RSS and wall time for a ``steps``-step run, end-of-run scoring included), a bare PyTorch loop of the
    same model (samples/s, peak RSS), model FLOPs utilisation against a 2048^2 fp32 matmul measured here, the
    authors' code (issue 10's figures), and DDP over 2 gloo processes at the same global batch vs 1 process."""
    threads = threads or os.cpu_count() or 1
    recipe = str(Path(__file__).resolve().parent.parent / "recipes" / "pretrain.py")
    torch.set_num_threads(threads)
    peak = matmul_peak_gflops()
    out: dict = {"preset": preset, "steps": steps, "threads": threads, "micro_batch": micro_batch, "matmul_peak_gflops": peak,
                 "authors_code": AUTHORS_CODE, "targets": SCALE_TARGETS}
    common = [f"env={preset}", "model=authors", "optim=authors", "scale=quick", f"seed={seed}", f"train.max_steps={steps}",
              "train.log_interval=1", f"train.eval_interval={steps}", "train.patience=1000", "logger.backends=[csv]",
              "progress=false", "device=cpu"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "data"
        _measured([sys.executable, "-c", f"from blrhac_rl.data import generate_dataset; "
                   f"generate_dataset({preset!r}, 'quick', {seed}, {str(data)!r}, progress=False)"], threads)
        ours = _measured([sys.executable, recipe, *common, f"train.micro_batch={micro_batch}", f"data_dir={data}",
                          f"out_dir={tmp / 'ours'}"], threads)
        rate = _logged_rate(tmp / "ours")
        out["ours"] = {"samples_per_s": rate, "peak_rss_mib": ours["peak_rss_mib"], "wall_s": ours["wall_s"],
                       "fixed_s": ours["wall_s"] - steps * 640 / rate}
        bare = json.loads(_measured([sys.executable, "-c", _BARE_RUN, str(data), str(steps), "640", str(seed), preset],
                                    threads)["stdout"].strip().splitlines()[-1])
        out["bare"] = bare
        train_flops_per_sample = 3 * bare["forward_flops"] / 640
        out["model_gflops_per_sample"] = train_flops_per_sample / 1e9
        out["ours"]["mfu"] = rate * train_flops_per_sample / (peak * 1e9)
        out["bare"]["mfu"] = bare["samples_per_s"] * train_flops_per_sample / (peak * 1e9)
        out["speedup_over_authors"] = rate / AUTHORS_CODE["samples_per_s"]
        out["rss_over_authors"] = ours["peak_rss_mib"] / (AUTHORS_CODE["peak_rss_gib"] * 1024)
        out["ours_over_bare"] = rate / bare["samples_per_s"]
        torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2", recipe]
        ddp = _measured([*torchrun, *common, f"train.micro_batch={micro_batch}", "score=false",
                         f"data_dir={data}", f"out_dir={tmp / 'ddp'}"], max(1, threads // 2))
        ddp_rate = _logged_rate(tmp / "ddp")
        out["ddp"] = {"processes": 2, "threads_per_process": max(1, threads // 2), "samples_per_s": ddp_rate,
                      "peak_rss_mib_per_process": ddp["peak_rss_mib"],
                      "scaling_efficiency": ddp_rate / rate}
    out["met"] = {
        "speedup_over_authors": out["speedup_over_authors"] >= SCALE_TARGETS["speedup_over_authors"],
        "peak_rss": out["ours"]["peak_rss_mib"] <= SCALE_TARGETS["peak_rss_mib"],
        "mfu": out["ours"]["mfu"] >= SCALE_TARGETS["mfu"],
    }
    return out
def assistant_benchmark(preset: str = "large", people: int = 50, episodes: int = 4, live_sessions: int = 1000,
                        export_episodes: int = 10_000, sync: str = "normal") -> dict:
    """The live assistant's figures (``serve/`` metrics): 50 concurrent clients against one server process,
    its RSS with 1,000 live sessions, exporting 10,000 recorded episodes. Needs the serve extra."""
    from .assistant.benchmark import serve_benchmark

    return serve_benchmark(preset, people, episodes, live_sessions, export_episodes, sync)
