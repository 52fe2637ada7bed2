"""Generate the demonstration datasets of one preset (paper Alg. 2).

    python recipes/generate.py env=small scale=quick seed=0 out_dir=results/small/data
"""

import hydra

from blrhac_rl.config import GenerateConfig, recipe, register_configs
from blrhac_rl.data import generate_dataset, load_dataset
from blrhac_rl.data.summary import dataset_summary
from blrhac_rl.training import resolve_device

register_configs("generate")


@hydra.main(config_path=None, config_name="generate", version_base="1.3")
@recipe
def main(config: GenerateConfig) -> None:
    path = generate_dataset(
        config.env, config.scale, config.seed, config.out_dir, chunk_size=config.chunk_size,
        device=resolve_device(config.device), progress=config.progress,
    )
    print(dataset_summary(load_dataset(path)))


if __name__ == "__main__":
    main()
