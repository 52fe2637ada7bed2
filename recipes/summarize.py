"""Summarize a sweep (a ``--multirun`` of pretrain.py or adapt.py): every job's results in one table, the best
setting per method on the eval split, one figure; all written into the sweep dir.

    python recipes/summarize.py sweep_dir=results/sweeps/adapt-2026-01-01_12-00-00
"""

import hydra

from blrhac_rl.config import SummarizeRecipe, recipe, register_configs
from blrhac_rl.studies.sweep import summarize_sweep

register_configs("summarize")


@hydra.main(config_path=None, config_name="summarize", version_base="1.3")
@recipe
def main(config: SummarizeRecipe) -> None:
    result = summarize_sweep(config)
    for c in result["chosen"]:
        values = ", ".join(f"{k}={v}" for k, v in c["chosen"].items()) or "-"
        print(f"{c['env']:>7} {c['setting']:>13} {c['method']:>20}: {values} (eval accuracy {c['accuracy']:.3f})")
    print("wrote " + ", ".join(str(f) for f in result["files"]))


if __name__ == "__main__":
    main()
