"""Recorded sessions as a dataset in generate.py's format (manifest.json names the source), for pretrain.py.

    python recipes/export_sessions.py db=sessions.sqlite out_dir=results/sessions-data
    python recipes/export_sessions.py db=sessions.sqlite out_dir=DIR episodes_per_person=5   # windows span 5 episodes
    python recipes/export_sessions.py db=sessions.sqlite out_dir=DIR mix_dir=results/kitchen-quick-seed0/data mix_weight=0.5
    python recipes/pretrain.py env=kitchen data_dir=DIR out_dir=results/real-model
"""

import hydra

from blrhac_rl.assistant.export import export_sessions
from blrhac_rl.config import ExportRecipe, recipe, register_configs

register_configs("export_sessions")


@hydra.main(config_path=None, config_name="export_sessions", version_base="1.3")
@recipe
def main(config: ExportRecipe) -> None:
    manifest = export_sessions(config)
    source = manifest["source"]
    train = manifest["counts"]["train"]
    mixed = f", {source['mix']['achieved_weight']:.0%} of train simulated" if source["mix"] else ""
    people, sessions = source["people"], source["sessions"]
    print(f"wrote {config.out_dir}: {source['episodes_used']} of {source['episodes']} recorded episodes of "
          f"{people['train'] + people['eval']} people (a study's participant is one person, whatever their sessions): "
          f"{people['train']} in train ({sessions['train']} sessions, {train['preferences']} blocks), "
          f"{people['eval']} in eval ({sessions['eval']} sessions){mixed}")


if __name__ == "__main__":
    main()
