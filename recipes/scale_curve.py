"""Is quick scale the cause? Table 1 as training grows: quick, 4x steps, the paper's data, a wider model.

    python recipes/scale_curve.py                                   # small and medium, ours
    python recipes/scale_curve.py protocol=authors budgets=[quick,steps_4x]
"""

import hydra

from blrhac_rl.config import ScaleCurveRecipe, recipe, register_configs
from blrhac_rl.report.scale_curve import scale_curve_markdown
from blrhac_rl.studies.layout import claim_out_dir
from blrhac_rl.studies.scale_curve import run_scale_curve

register_configs("scale_curve")


@hydra.main(config_path=None, config_name="scale_curve", version_base="1.3")
@recipe
def main(config: ScaleCurveRecipe) -> None:
    claim_out_dir(config.out_dir, config)
    rows = run_scale_curve(config)
    print(scale_curve_markdown(rows))
    print(f"wrote {config.out_dir}/scale_curve.csv, scale_curve.md and scale_curve_<env>.png")


if __name__ == "__main__":
    main()
