"""Online adaptation (paper Figs 3-4): Linear vs BLR-HAC vs Online Transformer, with compute accounting.

    python recipes/adapt.py env=small setting=both scale=quick seed=0 out_dir=results/adapt
    python recipes/adapt.py env=all adapt.seeds=3 adapt.update=logistic
    python recipes/adapt.py "adapt.methods=[linear,blrhac,{name:blrhac,update:normalised}]"   # two rules in one figure
"""

import hydra

from blrhac_rl.config import AdaptRecipe, recipe, register_configs
from blrhac_rl.studies.adaptation_study import run_adaptation_study
from blrhac_rl.studies.layout import claim_out_dir

register_configs("adapt")


@hydra.main(config_path=None, config_name="adapt", version_base="1.3")
@recipe
def main(config: AdaptRecipe) -> None:
    claim_out_dir(config.out_dir, config)
    result = run_adaptation_study(config)
    for row in result["switch"]:
        print(f"{row['env']:>7} {row['split']:>8} {row['method']:>20}: drop at switch {row['drop']:+.3f}, "
              f"recovery by the last episode {row['recovery']:+.3f}")
    for row in result["asking_summary"]:  # interventions against epsilon, and the error rate beside it
        if row["setting"] == config.settings[0]:
            asked = f"asks at eps {row['ask_epsilon']:<4}" if row["ask_epsilon"] is not None else "never asks   "
            print(f"{row['env']:>7} {row['split']:>8} {row['method']:>20}: {asked} interventions {row['interventions']:7.2f} "
                  f"per person, error of its placements {row['error_rate']:.3f}")
    print(f"wrote {config.out_dir}/adaptation.csv" + (", compute.csv" if config.compute else "")
          + (", asking.csv" if config.adapt.ask_epsilon else "") + " and figures")


if __name__ == "__main__":
    main()
