"""Simulated people playing a running server over HTTP, concurrently, as the adaptation protocol plays them.

    python recipes/simulate_clients.py url=http://127.0.0.1:8000 people=50 episodes=20 seed=0
    python recipes/simulate_clients.py url=... env=kitchen people=50 episodes=20 seed=0 out_dir=results/clients
    python recipes/simulate_clients.py url=... env=large people=50 episodes=4 rate=1000   # people who think
"""

import json
from pathlib import Path

import hydra

from blrhac_rl.assistant.clients import run
from blrhac_rl.config import SimulateRecipe, recipe, register_configs
from blrhac_rl.timing import latency_summary

register_configs("simulate_clients")


@hydra.main(config_path=None, config_name="simulate_clients", version_base="1.3")
@recipe
def main(config: SimulateRecipe) -> None:
    result = run(config)
    for label, acc in zip(result["episodes"], result["mean_accuracy"]):
        print(f"episode {label:>3}: accuracy {acc:.3f}")
    lat = latency_summary(result["latency_ms"])
    offered = "no think time" if config.rate is None else f"{config.rate:,.0f} clicks/s offered"
    print(f"{result['scored_corrections']} corrections after the warm-up in {result['wall_s']:.1f} s "
          f"({result['sustained_corrections_per_s']:,.0f}/s while everyone played, {offered}); step (correct + propose) round trips "
          f"p50 {lat['median']:.1f} ms, p99 {lat['p99']:.1f} ms")
    if config.out_dir is not None:
        out = Path(config.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / ".simulate_clients.json.tmp"
        tmp.write_text(json.dumps(result))
        tmp.replace(out / "simulate_clients.json")
        print(f"wrote {out / 'simulate_clients.json'}")


if __name__ == "__main__":
    main()
