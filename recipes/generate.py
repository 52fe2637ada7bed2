"""Generate the demonstration datasets of one preset (paper Alg. 2).

    python recipes/generate.py env=small scale=quick seed=0 out_dir=results/small/data
"""

import hydra

from blrhac_rl.config import GenerateConfig, register_configs, resolve_device
from blrhac_rl.data import generate_dataset, load_dataset
from blrhac_rl.data.summary import dataset_summary

register_configs()


@hydra.main(config_path=None, config_name="generate", version_base="1.3")
def main(cfg: GenerateConfig) -> None:
    path = generate_dataset(
        cfg.env,
        cfg.scale,
        cfg.seed,
        cfg.out_dir,
        chunk_size=cfg.chunk_size,
        device=resolve_device(cfg.device),
        progress=cfg.progress,
    )
    print(dataset_summary(load_dataset(path)))


if __name__ == "__main__":
    main()
