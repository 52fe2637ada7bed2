"""Online adaptation (paper Figs 3-4): Linear vs BLR-HAC vs Online Transformer, with compute accounting.

    python recipes/adapt.py env=small setting=both scale=quick seed=0 out_dir=results/adapt
    python recipes/adapt.py env=all adapt.seeds=3 adapt.update=logistic
"""

import hydra
from omegaconf import OmegaConf

from blrhac_rl.config import AdaptConfig, claim_out_dir, expand_envs, register_configs, resolve_device
from blrhac_rl.evaluation.adaptation_study import check_params, expand_settings, run_adaptation_study

register_configs()


@hydra.main(config_path=None, config_name="adapt", version_base="1.3")
def main(cfg: AdaptConfig) -> None:
    envs, settings, params = expand_envs(cfg.env), expand_settings(cfg.setting), OmegaConf.to_object(cfg.adapt)
    check_params(params)
    claim_out_dir(cfg.out_dir, OmegaConf.to_container(cfg, resolve=True))
    result = run_adaptation_study(
        envs, cfg.out_dir, settings, params, OmegaConf.to_object(cfg.model), seed=cfg.seed, scale=cfg.scale,
        optim=OmegaConf.to_object(cfg.optim), train=OmegaConf.to_object(cfg.train),
        logger=OmegaConf.to_object(cfg.logger), device=resolve_device(cfg.device), progress=cfg.progress,
    )
    for row in result["switch"]:
        print(f"{row['env']:>7} {row['split']:>8} {row['method']:>20}: drop at switch {row['drop']:+.3f}, "
              f"recovery by the last episode {row['recovery']:+.3f}")
    print(f"wrote {cfg.out_dir}/adaptation.csv, compute.csv and figures")


if __name__ == "__main__":
    main()
