"""Zero-shot coordination, paper Table 1: every backbone x head per env, trained (or reused) and scored.

    python recipes/zero_shot.py env=small scale=quick seed=0 out_dir=results/table1
    python recipes/zero_shot.py env=all                   # small, medium and large
"""

import hydra
from omegaconf import OmegaConf

from blrhac_rl.config import ZeroShotConfig, claim_out_dir, expand_envs, register_configs, resolve_device
from blrhac_rl.evaluation.table1 import run_zero_shot_study, zero_shot_markdown

register_configs()


@hydra.main(config_path=None, config_name="zero_shot", version_base="1.3")
def main(cfg: ZeroShotConfig) -> None:
    envs = expand_envs(cfg.env)
    claim_out_dir(cfg.out_dir, OmegaConf.to_container(cfg, resolve=True))
    rows = run_zero_shot_study(
        envs,
        cfg.out_dir,
        OmegaConf.to_object(cfg.model),
        seed=cfg.seed,
        scale=cfg.scale,
        backbones=list(cfg.backbones),
        heads=list(cfg.heads),
        optim=OmegaConf.to_object(cfg.optim),
        train=OmegaConf.to_object(cfg.train),
        logger=OmegaConf.to_object(cfg.logger),
        device=resolve_device(cfg.device),
        progress=cfg.progress,
    )
    print(zero_shot_markdown(rows))
    print(f"wrote {cfg.out_dir}/zero_shot.csv and zero_shot.md")


if __name__ == "__main__":
    main()
