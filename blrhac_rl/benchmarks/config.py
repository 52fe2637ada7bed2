"""recipes/benchmark.py's typed config, validated once (``blrhac_rl.config`` registers it with hydra)."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

from .. import checks
from ..errors import ConfigError
from ..modules.backbones import BACKBONES, table1_backbones
from ..presets import load_preset
from . import EXTRAS, SECTIONS


#: the folders of runs_dir the sections keep their reproductions in
RUN_FOLDERS = ("main_job", "protocol_ours", "protocol_both", "headline_without", "headline_with", "cost_small",
               "cost_housekeep_kitchen")


@dataclass
class BenchmarkConfig:
    """recipes/benchmark.py: the speed and memory figures, printed and written as JSON."""

    sections: list[str] = field(default_factory=SECTIONS.names)  #: sections to run, in this order (default: all)
    out: str = "results/benchmark.json"  #: where the JSON figures go (written atomically at the end)
    seconds: float = 2.0  #: env: measuring time per throughput figure
    batch_size: int = 8192  #: env: parallel episodes of the TorchRL path
    skip_paper: bool = False  #: env: skip the paper-scale large dataset generation (25 M steps)
    scale_preset: str = "large"  #: scale: env of the authors-size training figures
    scale_steps: int = 4  #: scale: training steps per run
    scale_micro_batch: int = 80  #: scale: the recipe's train.micro_batch (the authors' batch of 640 in 8 chunks)
    training_steps: int = 100  #: training: optimiser steps of each recipe run (and of its bare loop)
    training_repeats: int = 3  #: training: recipe/bare pairs per backbone, one after the other; the figures are each side's median
    training_backbones: list[str] = field(default_factory=table1_backbones)  #: training: backbones timed (head prior)
    study_participants: int = 1000  #: study: simulated participants going through the whole study flow at once (issue 43's target)
    study_rate: float = 300.0  #: study: requests/s they offer in all (seeded exponential think times)
    adaptation_preset: str = "large"  #: adaptation: env of the latency and throughput figures
    adaptation_people: int = 100  #: adaptation: people of Linear's and BLR-HAC's throughput runs
    adaptation_ot_people: int = 20  #: adaptation: people of the Online Transformer's throughput runs
    adaptation_episodes: int = 10  #: adaptation: episodes before the updates are timed, and of each throughput run
    assistant_preset: str = "large"  #: assistant: env of the live assistant's figures
    assistant_people: int = 50  #: assistant: concurrent simulated people against the server
    assistant_live_sessions: int = 1000  #: assistant: live sessions held when the server's RSS is read (at least 3 x assistant_people)
    assistant_export_episodes: int = 10000  #: assistant: recorded episodes exported
    load_competitors: int = 2  #: load: CPU-bound busy processes beside the loaded run
    reproduce_overrides: list[str] = field(default_factory=list)  #: main_job, protocol_cost, headline_cost: more overrides of their recipes/reproduce.py runs, after their own (the tests shrink them; the targets are for none)
    zero_shot_overrides: list[str] = field(default_factory=list)  #: zero_shot_wall, load: more overrides of their recipes/zero_shot.py runs (as above)
    pretrain_overrides: list[str] = field(default_factory=list)  #: scale: more overrides of its recipes/pretrain.py runs (as above)
    runs_dir: str = ""  #: main_job, protocol_cost, headline_cost, housekeep_cost: keep their reproductions (report, tables) in new folders under this one; empty = temp folders, removed

    def __post_init__(self):
        self.sections = list(self.sections)
        if not self.sections:
            raise ConfigError(f"sections: expected at least one of {SECTIONS.names()}")
        for name in self.sections:
            SECTIONS.check(name, "sections")
        repeated = sorted({name for name in self.sections if self.sections.count(name) > 1})
        if repeated:
            raise ConfigError(f"sections: expected each section once, got {repeated} more than once")
        for name in self.sections:
            if name in EXTRAS:
                extra, modules = EXTRAS[name]
                missing = [m for m in modules if importlib.util.find_spec(m) is None]
                if missing:
                    raise ConfigError(
                        f"sections: {name} needs the {extra} extra ({', '.join(missing)} not installed); install it "
                        f'with pip install -e ".[{extra}]" or leave {name} out of sections'
                    )
        if not str(self.out):
            raise ConfigError("out: expected a file path for the JSON figures, e.g. out=results/benchmark.json")
        checks.number(self.seconds, "seconds", low=0, strict=True)
        checks.positive_int(self.batch_size, "batch_size")
        if not isinstance(self.skip_paper, bool):
            raise ConfigError(f"skip_paper: expected true or false, got {self.skip_paper!r}")
        try:
            load_preset(self.scale_preset)
        except ConfigError as err:
            raise ConfigError(f"scale_preset: {err}") from None
        checks.positive_int(self.scale_steps, "scale_steps")
        checks.positive_int(self.scale_micro_batch, "scale_micro_batch")
        for name in ("adaptation_preset", "assistant_preset"):
            try:
                load_preset(getattr(self, name))
            except ConfigError as err:
                raise ConfigError(f"{name}: {err}") from None
        for name in ("adaptation_people", "adaptation_ot_people", "assistant_people", "assistant_export_episodes"):
            checks.positive_int(getattr(self, name), name)
        checks.integer(self.adaptation_episodes, "adaptation_episodes", low=2)
        if not isinstance(self.assistant_live_sessions, int) or self.assistant_live_sessions < 3 * self.assistant_people:
            raise ConfigError(f"assistant_live_sessions: expected an integer >= 3 x assistant_people "
                              f"({3 * self.assistant_people}), got {self.assistant_live_sessions!r}")
        for name in ("reproduce_overrides", "zero_shot_overrides", "pretrain_overrides"):
            setattr(self, name, [str(arg) for arg in getattr(self, name)])
            bad = [arg for arg in getattr(self, name) if "=" not in arg]
            if bad:
                raise ConfigError(f"{name}: expected key=value overrides, got {bad[0]!r}")
        checks.positive_int(self.training_steps, "training_steps")
        checks.positive_int(self.training_repeats, "training_repeats")
        self.training_backbones = list(self.training_backbones)
        if not self.training_backbones:
            raise ConfigError(f"training_backbones: expected at least one of {BACKBONES.names()}")
        for name in self.training_backbones:
            BACKBONES.check(name, "training_backbones")
        checks.positive_int(self.study_participants, "study_participants")
        checks.number(self.study_rate, "study_rate", low=0, strict=True)
        checks.integer(self.load_competitors, "load_competitors", low=0)
        if self.runs_dir:
            taken = [name for name in RUN_FOLDERS if (Path(self.runs_dir) / name).exists()]
            if taken:
                raise ConfigError(f"runs_dir: {Path(self.runs_dir) / taken[0]} exists; choose a new runs_dir (runs are never overwritten)")
