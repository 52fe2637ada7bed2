"""Write the Housekeep presets, envs/housekeep_<room>.yaml, from the shipped annotations, by one written rule.

    python scripts/housekeep_presets.py [--out envs] [--check]

The rule (``RULE`` below, repeated in each file's header):

* rooms: bathroom, bedroom, living_room, kitchen (by their number of receptacles);
* locations: every receptacle of the room, in the data's order;
* objects: ``OBJECTS`` per room, by :func:`blrhac_rl.housekeep.select_objects`: of the objects every annotator gives
  a correct place in the room and with at least ``far_annotations`` minority annotations there, those for which
  the room is most plausible relative to the other rooms (mean implausible share over all rooms minus the
  room's), ties by name;
* ``INSTANCES`` objects per episode, drawn with replacement from the room's objects;
* capacity ``CAPACITY`` per receptacle (two instances of one object fit their first choice);
* the person picks a random remaining object and puts it where their annotation ranks it best among the free
  places (``person: {pick: uniform, temperature: 0}``: the data says nothing about the order a person tidies in,
  and a person's own ranking is most likely under temperature 0; docs/housekeep.md).

``--check`` writes nothing and fails when a shipped file differs from what the rule gives (the tests run it).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import yaml

from blrhac_rl.housekeep import HOUSEKEEP_ROOMS, LICENCE_FILE, load_annotations, receptacles, select_objects
from blrhac_rl.presets import PopulationConfig, load_preset

ROOMS = HOUSEKEEP_ROOMS
OBJECTS = 12
INSTANCES = 8
CAPACITY = 2
ENVS = Path(__file__).resolve().parents[1] / "envs"


def preset_text(room: str) -> str:
    """The YAML file of ``room``'s preset: a header that states the rule and the source, then the fields."""
    data = load_annotations()
    held = PopulationConfig()
    objects = select_objects(data, room, OBJECTS, held.far_annotations)
    locations = receptacles(data, room)
    source = data.source
    fields = {
        "name": f"housekeep_{room}",
        "num_objects": len(objects),
        "num_locations": len(locations),
        "num_instances": INSTANCES,
        "capacity": CAPACITY,
        "replacement": True,
        "object_names": list(objects),
        "location_names": list(locations),
        "population": {
            "kind": "housekeep", "room": room, "train": 1000, "eval": 100, "test": 100, "test_far": 100,
            "eval_annotations": held.eval_annotations, "test_annotations": held.test_annotations,
            "far_annotations": held.far_annotations,
        },
        "person": {"pick": "uniform", "temperature": 0.0},
    }
    header = (
        f"# Housekeep {room}: real people's rankings (Kant et al., ECCV 2022; MIT, see blrhac_rl/_data/{LICENCE_FILE}),\n"
        f"# {source['repository']}@{source['commit'][:12]} {source['path']} (sha256 {source['sha256'][:16]}...).\n"
        f"# Written by scripts/housekeep_presets.py; do not edit: rerun it. The rule: every receptacle of the room;\n"
        f"# the {OBJECTS} objects every annotator places somewhere in the room, with >= {held.far_annotations} minority annotations, for which\n"
        f"# the room is most plausible against the other rooms; {INSTANCES} objects per episode (with replacement); capacity\n"
        f"# {CAPACITY} per receptacle; the person takes a random object to their best free place (docs/housekeep.md).\n"
    )
    text = header + yaml.safe_dump(fields, sort_keys=False, width=120)
    load_preset(yaml.safe_load(text))  # what is written validates
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ENVS), help="where to write (default: the project's envs/)")
    parser.add_argument("--check", action="store_true", help="write nothing; fail when a file differs")
    args = parser.parse_args(argv)
    out, stale = Path(args.out), []
    for room in ROOMS:
        path, text = out / f"housekeep_{room}.yaml", preset_text(room)
        if args.check:
            if not path.is_file() or path.read_text() != text:
                stale.append(str(path))
            continue
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
        print(f"wrote {path}")
    if stale:
        print(f"error: {', '.join(stale)}: not what scripts/housekeep_presets.py writes; rerun it", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
