"""Behaviour-cloning pretraining of psi (paper Alg. 3): one backbone x head on one preset's dataset.

    python recipes/pretrain.py env=small backbone=transformer head=prior scale=quick seed=0 out_dir=results/tf
    python recipes/pretrain.py ... resume=true        # continue an interrupted run from out_dir/last.pt
    python recipes/pretrain.py ... model=authors      # the authors' Transformer (d 256, 10 layers, 2 heads)
"""

import dataclasses
import json

import hydra
from omegaconf import OmegaConf

from blrhac_rl.config import PretrainConfig, register_configs, resolve_device
from blrhac_rl.pretraining import pretrain

register_configs()


@hydra.main(config_path=None, config_name="pretrain", version_base="1.3")
def main(cfg: PretrainConfig) -> None:
    model_cfg = dataclasses.replace(OmegaConf.to_object(cfg.model), backbone=cfg.backbone, head=cfg.head)
    result = pretrain(
        cfg.env,
        model_cfg,
        data_dir=cfg.data_dir,
        out_dir=cfg.out_dir,
        seed=cfg.seed,
        scale=cfg.scale,
        loss=cfg.loss,
        optim=OmegaConf.to_object(cfg.optim),
        train=OmegaConf.to_object(cfg.train),
        logger=OmegaConf.to_object(cfg.logger),
        device=resolve_device(cfg.device),
        resume=cfg.resume,
        progress=cfg.progress,
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    print(json.dumps({k: v for k, v in result.items() if k != "signature"}, indent=2))


if __name__ == "__main__":
    main()
