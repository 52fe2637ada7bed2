"""Reproduce the paper end to end: datasets, pretraining, Table 1, adaptation, compute, figures, report.md.

    python recipes/reproduce.py env=small scale=quick          # the README's main job
    python recipes/reproduce.py env=all scale=quick seed=1
"""

import hydra

from blrhac_rl.config import ReproduceRecipe, recipe, register_configs
from blrhac_rl.studies.layout import claim_out_dir
from blrhac_rl.studies.reproduce import reproduce

register_configs("reproduce")


@hydra.main(config_path=None, config_name="reproduce", version_base="1.3")
@recipe
def main(config: ReproduceRecipe) -> None:
    claim_out_dir(config.out_dir, config)
    report = reproduce(config)
    print(report.read_text())
    print(f"wrote {report}")


if __name__ == "__main__":
    main()
