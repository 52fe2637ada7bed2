"""Reproduce the paper end to end: datasets, pretraining, Table 1, adaptation, compute, figures, report.md.

    python recipes/reproduce.py env=small scale=quick          # the README's main job
    python recipes/reproduce.py env=all scale=quick seed=1
"""

import hydra
from omegaconf import OmegaConf

from blrhac_rl.config import ReproduceConfig, claim_out_dir, expand_envs, register_configs, resolve_device
from blrhac_rl.evaluation.adaptation_study import check_params, expand_settings
from blrhac_rl.reproduce import reproduce

register_configs()


@hydra.main(config_path=None, config_name="reproduce", version_base="1.3")
def main(cfg: ReproduceConfig) -> None:
    envs, settings, params = expand_envs(cfg.env), expand_settings(cfg.setting), OmegaConf.to_object(cfg.adapt)
    check_params(params)
    claim_out_dir(cfg.out_dir, OmegaConf.to_container(cfg, resolve=True))
    report = reproduce(
        envs, cfg.out_dir, OmegaConf.to_object(cfg.model), params, settings, seed=cfg.seed, scale=cfg.scale,
        backbones=list(cfg.backbones), heads=list(cfg.heads), optim=OmegaConf.to_object(cfg.optim),
        train=OmegaConf.to_object(cfg.train), logger=OmegaConf.to_object(cfg.logger),
        device=resolve_device(cfg.device), progress=cfg.progress,
    )
    print(report.read_text())
    print(f"wrote {report}")


if __name__ == "__main__":
    main()
