"""Behaviour-cloning pretraining of psi (paper Alg. 3): one backbone x head on one preset's dataset.

    python recipes/pretrain.py env=small model.backbone=transformer model.head=prior scale=quick seed=0 out_dir=results/tf
    python recipes/pretrain.py ... resume=true        # continue an interrupted run from out_dir/last.pt
    python recipes/pretrain.py ... model=authors optim=authors   # the authors' Transformer (d 256, 10 layers, 2 heads)
    python recipes/pretrain.py ... "loss={name:bc_smooth,epsilon:0.05}"   # another loss, with its settings
    torchrun --standalone --nproc-per-node=2 recipes/pretrain.py ...   # one model, DDP over 2 processes (gloo / nccl)

The loop (sample -> loss -> backward -> step -> evaluate -> checkpoint) is ``blrhac_rl.training.pretrain``:
one screen, shared with the studies that pretrain.
"""

import hydra

from blrhac_rl.config import PretrainRecipe, recipe, register_configs
from blrhac_rl.evaluation.zero_shot import zero_shot_scorer
from blrhac_rl.jsonio import dumps
from blrhac_rl.training import pretrain

register_configs("pretrain")


@hydra.main(config_path=None, config_name="pretrain", version_base="1.3")
@recipe
def main(config: PretrainRecipe) -> None:
    scorer = zero_shot_scorer(config.preset.name, config.model, config.seed, config.torch_device, config.train.eval_batch,
                              config.loss)
    result = pretrain(config, score=scorer if config.score else None)
    # strict JSON, as metrics.json: recorded people's unknown theta makes their regret NaN, printed as null
    print(dumps({k: v for k, v in result.items() if k != "signature"}, indent=2))


if __name__ == "__main__":
    main()
