"""Speed and memory figures of blrhac-rl, printed and written as JSON (one section at a time,
``blrhac_rl/benchmarks/<section>.py``).

    python recipes/benchmark.py                                  # every section
    python recipes/benchmark.py sections=[env] skip_paper=true   # only the env figures, no 25 M-step generation
    python recipes/benchmark.py sections=[training,adaptation]
    python recipes/benchmark.py sections=[training] training_steps=100 training_backbones=[mlp]   # the recipe's step vs a bare loop
    python recipes/benchmark.py sections=[scale]                 # the authors' model size: samples/s, peak RSS, MFU, DDP
    python recipes/benchmark.py sections=[assistant]             # the live assistant (needs the serve extra)
    python recipes/benchmark.py sections=[study]                 # 1,000 participants through a whole study flow at 300 req/s (serve extra)
    python recipes/benchmark.py sections=[load] load_competitors=2   # the main job's pretraining beside busy processes
    python recipes/benchmark.py sections=[main_job]              # recipes/reproduce.py env=small scale=quick, wall time
    python recipes/benchmark.py sections=[headline_cost]         # the main job with its headline vs without, back to back
    python recipes/benchmark.py sections=[housekeep_cost]        # env=housekeep_kitchen against env=small, side by side
"""

import json

import hydra
from omegaconf import OmegaConf

from blrhac_rl.benchmarks import section
from blrhac_rl.benchmarks.common import machine, write_json, yardstick
from blrhac_rl.config import BenchmarkRecipe, fail, register_configs
from blrhac_rl.errors import ConfigError

register_configs("benchmark")


@hydra.main(config_path=None, config_name="benchmark", version_base="1.3")
def main(cfg) -> None:
    try:
        config: BenchmarkRecipe = OmegaConf.to_object(cfg)
        modules = {name: section(name) for name in config.sections}
    except ValueError as err:
        fail(err)
    results = {"machine": machine()}
    try:
        for name, module in modules.items():
            results[name] = module.run(config)
            print(module.format(results[name]), flush=True)
    except ConfigError as err:
        fail(err)
    results["machine"]["yardstick_after"] = yardstick()  # the machine's speed drifts within a long run too
    print(f"wrote {write_json(results, config.out)}")
    print(json.dumps(results["machine"]))


if __name__ == "__main__":
    main()
