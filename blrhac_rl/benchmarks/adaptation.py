"""Online adaptation on one warm machine: the bilinear decision alone, BLR-HAC vs the Online Transformer
(decision and update latency after the warm-up), and batched adaptation throughput through the TorchRL env."""

from __future__ import annotations

import time

import torch
from tensordict import TensorDict

from .. import keys
from ..agents.blrhac import BLRHACAgent
from ..agents.linear import LinearAgent
from ..agents.online_transformer import OnlineTransformerAgent
from ..envs.torchrl_env import SurfaceRearrangementEnv
from ..evaluation.adaptation import Protocol, run_protocol
from ..modules.bilinear import BilinearPolicy
from ..modules.model import ModelConfig, make_model
from ..population import make_population
from ..presets import load_preset
from ..seeding import derive_seed, generator
from ..studies.accounting import play
from .common import latency


def bilinear_decision_latency(preset: str = "large", repeats: int = 2000, seed: int = 0) -> dict:
    """Batch-1 decision of the bilinear theta-policy alone (no psi): logits = theta_hat[a_h], mask, argmax."""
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
    return {"preset": preset, **latency(lambda: policy(td), warmup=100, repeats=repeats)}


def adaptation_benchmark(preset: str = "large", people: int = 100, ot_people: int = 20, episodes: int = 10, seed: int = 0) -> dict:
    """BLR-HAC vs the Online Transformer on one warm machine: decision latency after the warm-up (BLR-HAC: the
    bilinear policy alone), update wall time (batch 1, same run), and batched adaptation throughput
    (person-steps/s) through the TorchRL env.

    psi is a transformer/prior model of the default (quick) size, freshly initialised: costs depend on its size,
    not on what it learned. Updates are timed after a warm-up + ``episodes`` episodes with one person; the
    Online Transformer's update is its 5 SGD steps on the person's last K decisions (the authors' protocol).
    Its throughput is measured twice, with the copies' attention fused (PyTorch's kernel, which vmap runs as a
    loop over people: the code before this benchmark's change) and unfused (batched matmuls, the default)."""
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
        decisions[name] = latency(lambda: agent.act(obs.clone()), warmup=5, repeats=200 if name == "blrhac" else 50)
        update = agent.cost_calls(obs, stepped)["update"]
        timings[name] = latency(update, warmup=1, repeats=3 if agent.heavy_update else 500)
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


def run(cfg) -> dict:
    """``bilinear_decision`` and ``adaptation``, both on ``cfg.adaptation_preset`` (large)."""
    return {
        "bilinear_decision": bilinear_decision_latency(cfg.adaptation_preset),
        "adaptation": adaptation_benchmark(cfg.adaptation_preset, people=cfg.adaptation_people,
                                           ot_people=cfg.adaptation_ot_people, episodes=cfg.adaptation_episodes),
    }


def format(result: dict) -> str:
    bilinear, adapt = result["bilinear_decision"], result["adaptation"]
    preset = adapt["preset"]
    lines = [
        f"bilinear decision ({bilinear['preset']}, batch 1, no psi): p50 {bilinear['median_us']:.1f} us, p99 {bilinear['p99_us']:.1f} us"
    ]
    lat = adapt["update_latency"]
    lines.append(
        f"update latency ({preset}, batch 1): BLR-HAC {lat['blrhac']['median_us']:,.1f} us, Online Transformer "
        f"{lat['online_transformer']['median_us']:,.0f} us -> ratio {adapt['update_ratio_online_transformer_over_blrhac']:,.0f}x"
    )
    dec = adapt["decision_latency_after_warmup"]
    lines.append(
        f"decision latency after the warm-up ({preset}, batch 1): BLR-HAC p50 {dec['blrhac']['median_us']:,.1f} / "
        f"p99 {dec['blrhac']['p99_us']:,.1f} us, Online Transformer p50 {dec['online_transformer']['median_us']:,.0f} / "
        f"p99 {dec['online_transformer']['p99_us']:,.0f} us"
    )
    for name, rate in adapt["person_steps_per_s"].items():
        people = adapt["people"]["online_transformer" if name.startswith("online") else name]
        lines.append(f"batched adaptation throughput ({preset}, {people} people): {name} {rate:,.0f} person-steps/s")
    lines.append(f"Online Transformer protocol, unfused over fused attention: {adapt['online_transformer_speedup_unfused_over_fused']:.2f}x")
    return "\n".join(lines)
