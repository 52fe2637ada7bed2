"""Zero-shot coordination, paper Table 1: every backbone x head per env, trained (or reused) and scored.

    python recipes/zero_shot.py env=small scale=quick seed=0 out_dir=results/table1
    python recipes/zero_shot.py env=all                   # small, medium and large
    python recipes/zero_shot.py "losses=[bc,{name:bc_smooth,epsilon:0.1}]"   # every model under both losses (loss column)
"""

import hydra

from blrhac_rl.config import ZeroShotRecipe, recipe, register_configs
from blrhac_rl.report.table1 import zero_shot_markdown
from blrhac_rl.studies.layout import claim_out_dir
from blrhac_rl.studies.table1 import run_zero_shot_study

register_configs("zero_shot")


@hydra.main(config_path=None, config_name="zero_shot", version_base="1.3")
@recipe
def main(config: ZeroShotRecipe) -> None:
    claim_out_dir(config.out_dir, config)
    rows = run_zero_shot_study(config)
    print(zero_shot_markdown(rows))
    print(f"wrote {config.out_dir}/zero_shot.csv and zero_shot.md")


if __name__ == "__main__":
    main()
