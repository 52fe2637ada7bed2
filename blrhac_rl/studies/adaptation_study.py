"""The adaptation study behind Figs 3-4: every method x split x setting x seed per env, plus the compute
accounting of each method (``compute.csv``).

The Online Transformer's learning rate (and the SGD learning rate of BLR-HAC's ``authors`` warm start) is, unless
``adapt.ot_lr`` is set, chosen per env from the paper's sweep (1e-2 .. 1e-5) on the **eval** split: each
candidate runs the stationary protocol with ``adapt.sweep_people`` eval people, the one with the highest mean
accuracy over the scored episodes is kept (``ot_lr_sweep.csv``). A run that fine-tunes with another loss than the
study's (the authors' ``finetune_loss``, issue 16 fact 13) gets the lr of a sweep under that loss, on the same
people (the CSV's ``finetune_loss`` column). The test splits never inform the choice. The
posterior methods' prior precision (``adapt.bayes_precision``) is chosen the same way from ``PRECISION_SWEEP``
(``precision_sweep.csv``).

With ``adapt.ask_epsilon``, every decision's confidence is recorded, each method of our protocol also plays the
eval split once more (``adapt.sweep_people`` people, stationary) to calibrate its asking threshold for each
epsilon (:mod:`~blrhac_rl.evaluation.asking`), and ``asking.csv`` / ``asking_summary.csv`` score asking on the
test splits, beside the same runs without it.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from .. import keys
from ..agents.methods import (
    METHODS, OT_LR_SWEEP, PRECISION_SWEEP, AgentParams, checkpoint_key, identity, make_agent, with_overrides,
)
from ..evaluation.adaptation import (
    ADAPTATION_COLUMNS, SUMMARY_COLUMNS, ProtocolResult, adaptation_rows, block_batch, run_protocols, switch_summary,
)
from ..evaluation.asking import ASKING_COLUMNS, ASKING_SUMMARY_COLUMNS, asking_rows, asking_summary, calibrate
from ..modules.model import ModelConfig
from ..parallel import JobPool, intra_op_threads
from ..population import Population, make_population
from ..presets import Preset
from ..progress import progress_bar
from ..registry import spec_name
from ..report.figures import adaptation_figures, asking_figure
from ..report.tables import write_csv
from ..seeding import derive_seed
from ..training.logger import Loggers, logged_config
from ..training.pretrain import make_dataset
from . import layout
from .accounting import COMPUTE_COLUMNS, compute_row
from .config import SWEEP_SPLIT, AdaptConfig, AdaptParams
from .protocols import PROTOCOLS, ProtocolOptions
from .table1 import pretrain_all, pretrain_config

SWEEP_COLUMNS = ("env", "ot_lr", "accuracy", "people", "episodes", "chosen", "finetune_loss", "loss")
PRECISION_COLUMNS = ("env", "bayes_precision", "accuracy", "people", "episodes", "chosen", "loss")


#: how psi was trained, as an adaptation run reads it: (``adapt.psi_rack``, ``adapt.psi_padding``,
#: ``adapt.psi_pretraining``); ours first
PsiOptions = tuple[str, str, str]
OURS_PSI: PsiOptions = ("episode", "left_pad", "bc")


def psi_options(params: AgentParams, method: str) -> PsiOptions:
    """The psi a job of ``method`` with ``params`` (and its spec's own values) runs: ours for a method that runs no
    psi at test time."""
    params = with_overrides(method, params)
    return (params.psi_rack, params.psi_padding, params.psi_pretraining) if "psi_rack" in METHODS[method].reads else OURS_PSI


@dataclass
class Psi:
    """One env's pretrained models by how they were trained (:data:`PsiOptions`: the authors' rack and padding
    options of issue 16, facts 8 and 1): their ``best.pt`` by ``"<backbone>-<head>"`` and their config; and each
    split's first sequence (person 0, episode 0's corrections), which a psi trained on the authors' rack is shown."""

    checkpoints: dict[PsiOptions, dict[str, Path]]
    models: dict[PsiOptions, ModelConfig]
    first_sequences: dict[str, tuple[int, ...]]

    def of(self, params: AgentParams, method: str, split: str) -> tuple[dict[str, Path], ModelConfig, tuple | None]:
        """The checkpoints, model config and first sequence a job of ``method`` on ``split`` with ``params`` reads."""
        options = psi_options(params, method)
        first = self.first_sequences[split] if options[0] != "episode" else None
        return self.checkpoints[options], self.models[options], first


def psi_needed(cfg: AdaptConfig) -> list[PsiOptions]:
    """How the study's psi must have been trained: ours (the sweeps, compute.csv, every method without a psi at
    test time), and every rack and padding a protocol shows a method that reads them."""
    needed = {OURS_PSI}
    for name in cfg.protocols:
        for method in protocol_methods(cfg, name):
            needed |= {psi_options(PROTOCOLS[name].params(cfg.adapt, setting), method) for setting in cfg.settings}
    return sorted(needed)


def psi_protocol(options: PsiOptions) -> ProtocolOptions:
    """The protocol options a psi of ``options`` is trained under (with its loss, what names its model's folder)."""
    rack, padding, _ = options
    return ProtocolOptions(rack=rack, history_padding=padding)


def pretrain_needed(cfg: AdaptConfig, preset, dataset) -> Psi:
    """Train (or reuse) the models ``cfg.adapt.methods`` need, every way of :func:`psi_needed`."""
    needed = sorted({METHODS[m].checkpoint for m in cfg.adapt.methods} - {None})
    ways = psi_needed(cfg)
    runs = {way: [pretrain_config(cfg, preset, b, h, psi_protocol(way), loss=way[2]) for b, h in needed] for way in ways}
    pretrain_all(cfg, [run for way in ways for run in runs[way]])
    store = layout.store(cfg)
    checkpoints = {
        way: {checkpoint_key(b, h): layout.best_checkpoint(store, preset.name, b, h, run.variant)
              for (b, h), run in zip(needed, runs[way])}
        for way in ways
    }
    models = {way: psi_protocol(way).model(cfg.model) for way in ways}
    firsts = {split: tuple(dataset[split].transitions[keys.CORRECTION][0, 0].tolist()) for split in (*cfg.adapt.splits, SWEEP_SPLIT)}
    return Psi(checkpoints, models, firsts)


def needs_precision(params, methods=None) -> bool:
    """Whether a method of the study (or of ``methods``) has a posterior whose prior precision is not set."""
    methods = params.methods if methods is None else methods
    return any("bayes_precision" in METHODS[m].reads and with_overrides(m, params).bayes_precision is None for m in methods)


def needs_psi_lr(params, methods=None) -> bool:
    """Whether a method of the study (or of ``methods``) fine-tunes psi (so the SGD learning rate must be known)."""
    methods = params.methods if methods is None else methods
    for method in methods:
        mine, name = with_overrides(method, params), spec_name(method)
        if name == "online_transformer" or (name == "blrhac" and mine.warm_start_init == "authors" and mine.schedule == "warm_start"):
            return True
    return False


@dataclass
class ProtocolJob:
    """One method with the people of one split, under every protocol of ``settings`` (played by
    :func:`~blrhac_rl.evaluation.adaptation.run_protocols`, which shares their common episodes): a unit of work
    that a worker process runs (:func:`play`)."""

    method: str
    preset: Preset
    population: Population
    split: str
    settings: list[str]
    params: AdaptParams
    psi: Psi
    seed: int  #: the protocol's seed
    agent_seed: int
    device: str
    people: int
    record: bool = False  #: keep every decision's confidence and correctness (asking; not under the authors' blocks)


def play(job: ProtocolJob) -> tuple[list[ProtocolResult], float]:
    """The job's results, one per setting, and its seconds. The settings share one agent and their common
    episodes; a setting of the authors' blocks has its own agent (its batch is its blocks)."""
    start = time.perf_counter()
    protocols = [job.params.protocol(setting, job.method) for setting in job.settings]
    groups = [[i for i, p in enumerate(protocols) if not p.block]] + [[i] for i, p in enumerate(protocols) if p.block]
    results: list[ProtocolResult | None] = [None] * len(protocols)
    checkpoints, model, first = job.psi.of(job.params, job.method, job.split)
    for group in filter(None, groups):
        agent = make_agent(
            job.method, job.preset, block_batch(job.people, protocols[group[0]].block), params=job.params,
            checkpoints=checkpoints, model_config=model, seed=job.agent_seed, device=job.device,
            first_sequence=None if first is None else torch.tensor(first),
        )
        outcome = run_protocols(agent, job.population, job.split, [protocols[i] for i in group], seed=job.seed,
                                device=job.device, num_people=job.people, record=job.record and not protocols[group[0]].block)
        for i, result in zip(group, outcome):
            results[i] = result
    return results, time.perf_counter() - start


def job_timing(job: ProtocolJob, seconds: float, protocols: list[str] | None = None) -> dict:
    """One row of the study's ``timing``: which job, for which protocols (a study run; none for a sweep's or a
    calibration's job), how long."""
    lr = job.params.ot_lr if spec_name(job.method) == "online_transformer" else None
    row = {"env": job.preset.name, "method": job.method, "split": job.split, "settings": "+".join(job.settings)}
    if protocols is not None:
        row["protocols"] = "+".join(protocols)
    return {**row, "ot_lr": lr, "people": job.people, "seconds": round(seconds, 2)}


def sweep_jobs(cfg: AdaptConfig, preset, population, psi: Psi, loss: str | None = None) -> list[ProtocolJob]:
    """The paper's sweep on the eval split (see the module doc): one stationary Online Transformer job per lr,
    fine-tuning with ``loss`` (default: the study's ``adapt.finetune_loss``; the same people under each loss)."""
    params = cfg.adapt if loss is None else dataclasses.replace(cfg.adapt, finetune_loss=loss)
    seed = derive_seed(cfg.seed, "ot_lr_sweep")
    return [
        ProtocolJob("online_transformer", preset, population, SWEEP_SPLIT, ["stationary"],
                    dataclasses.replace(params, ot_lr=lr), psi, seed, derive_seed(seed, "agent"),
                    str(cfg.torch_device), min(params.sweep_people, len(population[SWEEP_SPLIT])))
        for lr in OT_LR_SWEEP
    ]


def precision_jobs(cfg: AdaptConfig, preset, population, psi: Psi) -> list[ProtocolJob]:
    """The prior precision's sweep on the eval split: one stationary blrhac_bayes job per value."""
    seed = derive_seed(cfg.seed, "precision_sweep")
    return [
        ProtocolJob("blrhac_bayes", preset, population, SWEEP_SPLIT, ["stationary"],
                    dataclasses.replace(cfg.adapt, bayes_precision=value), psi, seed,
                    derive_seed(seed, "agent"), str(cfg.torch_device), min(cfg.adapt.sweep_people, len(population[SWEEP_SPLIT])))
        for value in PRECISION_SWEEP
    ]


def calibration_jobs(cfg: AdaptConfig, preset, population, psi: Psi, params) -> list[ProtocolJob]:
    """asking's calibration: every method of our protocol, stationary, on the eval split, recorded."""
    seed = derive_seed(cfg.seed, "ask_calibration")
    people = min(cfg.adapt.sweep_people, len(population[SWEEP_SPLIT]))
    return [ProtocolJob(method, preset, population, SWEEP_SPLIT, ["stationary"], params, psi, seed,
                        derive_seed(seed, "agent", method), str(cfg.torch_device), people, record=True)
            for method in protocol_methods(cfg, "ours")]


def thresholds(reference: ProtocolResult, params: AdaptParams) -> tuple[dict[float, float], int]:
    """A method's asking threshold for each of ``params.ask_epsilon``, from its recorded eval run (warm-up left
    out), and how many decisions calibrated them."""
    warm = params.warmup_episodes
    confidence, correct = reference.confidence[:, warm:], reference.correct[:, warm:]
    return {eps: calibrate(confidence, correct, eps) for eps in params.ask_epsilon}, confidence.numel()


def sweep_rows(preset, jobs: list[ProtocolJob], results: list[list[ProtocolResult]], field: str = "ot_lr") -> tuple[float, list[dict]]:
    """The chosen value of ``field`` (the lr, or the prior precision) and the sweep's rows: mean accuracy over
    the scored episodes per value (``loss``: the swept method's psi's pretraining loss)."""
    rows = []
    for job, ((result,), _) in zip(jobs, results):
        protocol = job.params.protocol("stationary")
        scored = result.accuracy[:, protocol.warmup_episodes:]
        rows.append({"env": preset.name, field: getattr(job.params, field), "accuracy": float(scored.mean()),
                     "people": job.people, "episodes": protocol.episodes, "chosen": False,
                     "finetune_loss": job.params.finetune_loss, "loss": identity(job.method, job.params)["loss"]})
    best = choose_on_eval(rows, lambda r: r[field])
    best["chosen"] = True
    return best[field], rows


def study_jobs(
    cfg: AdaptConfig, preset, population, psi: Psi, params, methods, settings=None
) -> list[ProtocolJob]:
    """Every (method, split, protocol seed) of ``methods`` with ``params``, the ``settings`` (default: the
    config's) in one job."""
    jobs = []
    for method in methods:
        for split in params.splits:
            for k in range(params.seeds):
                run_seed = derive_seed(cfg.seed, "protocol", k)
                jobs.append(ProtocolJob(
                    method, preset, population, split, list(settings or cfg.settings), params, psi,
                    run_seed, derive_seed(run_seed, "agent", method), str(cfg.torch_device),
                    min(params.num_people, len(population[split])), record=bool(params.ask_epsilon),
                ))
    return jobs


def protocol_methods(cfg: AdaptConfig, protocol: str) -> list[str]:
    """The methods a protocol runs: ours every method of the study; the authors' and their options the paper's
    methods only, as registered (their evaluators have no ablations, nor a method with other settings)."""
    methods = cfg.adapt.methods
    return methods if protocol == "ours" else [m for m in methods if METHODS[m].group == "paper" and m == spec_name(m)]


def run_key(method: str, params: AgentParams) -> tuple:
    """What makes two runs of ``method`` the same run: the params fields its builder reads, and how the
    two settings meet people."""
    return (method, params.switch_schedule, params.stationary_schedule,
            *(getattr(params, name) for name in METHODS[method].reads))


@dataclass
class Variant:
    """One run of a method with one set of params, and the settings (of any protocol) that need it."""

    method: str
    params: AgentParams
    settings: list[str]


def plan_variants(cfg: AdaptConfig, base: AgentParams) -> tuple[list[Variant], dict[tuple, tuple]]:
    """The distinct runs every protocol of the study needs (protocols whose params agree for a method share its
    run), and for every (protocol, method, setting) the run key it reads its results from."""
    variants: dict[tuple, Variant] = {}
    alias = {}
    for name in cfg.protocols:
        options = PROTOCOLS[name]
        for method in protocol_methods(cfg, name):
            for setting in cfg.settings:
                params = with_overrides(method, options.params(base, setting))
                key = run_key(method, params)
                variants.setdefault(key, Variant(method, params, []))
                if setting not in variants[key].settings:
                    variants[key].settings.append(setting)
                alias[(name, method, setting)] = key
    return list(variants.values()), alias


def served_by(alias: dict[tuple, tuple], key: tuple) -> list[str]:
    """The protocols (in the study's order) that read the run ``key``, from :func:`plan_variants`' alias map."""
    return list(dict.fromkeys(name for (name, _, _), run in alias.items() if run == key))


def choose_on_eval(candidates, setting):
    """The candidate with the highest eval-split ``accuracy``; ties go to the larger ``setting(candidate)`` (the
    larger learning rate). The one rule behind the ot_lr choice and a sweep summary's best per method."""
    return max(candidates, key=lambda c: (c["accuracy"], setting(c)))


def run_adaptation_study(cfg: AdaptConfig) -> dict[str, list[dict]]:
    """Write adaptation.csv, the switch summary, compute.csv, the lr sweep and the figures into ``cfg.out_dir``.

    The protocol runs are independent jobs (:class:`ProtocolJob`), run side by side in ``cfg.job_workers``
    processes: first the lr sweep and the runs that need no lr, then, once each env's lr is chosen, the runs
    that fine-tune psi. Under several protocols (``protocol=both``) a method runs once per distinct set of the
    params it reads (:func:`plan_variants`): a protocol that changes nothing it reads shares ours. The compute
    accounting times batch-1 latencies, so it runs alone, afterwards, with our params (unless ``cfg.compute`` is
    off)."""
    out_dir = Path(cfg.out_dir)
    envs = []
    for preset in cfg.presets:
        dataset = make_dataset(cfg, layout.data_dir(layout.store(cfg), preset.name), preset)
        envs.append((preset, make_population(preset, cfg.seed), pretrain_needed(cfg, preset, dataset)))
    base = cfg.adapt
    variants, alias = plan_variants(cfg, base)
    lr_late = [v for v in variants if base.ot_lr is None and needs_psi_lr(v.params, [v.method])]
    precision_late = [v for v in variants if needs_precision(v.params, [v.method])]
    late = lr_late + [v for v in precision_late if v not in lr_late]
    early = [v for v in variants if v not in late]
    # the lr is swept under the study's own loss, and under each other loss a late run fine-tunes with
    lr_losses = list(dict.fromkeys([base.finetune_loss] + [v.params.finetune_loss for v in lr_late])) if lr_late else []
    per_variant = len(base.splits) * base.seeds
    sweeps_per_env = len(OT_LR_SWEEP) * len(lr_losses) + (len(PRECISION_SWEEP) if precision_late else 0)
    calibrating = len(protocol_methods(cfg, "ours")) if base.ask_epsilon else 0
    total = (len(variants) * per_variant + sweeps_per_env + calibrating) * len(envs)
    sweep, precision_sweep, params_of, done, timing, calibration = [], [], {}, {}, [], {}
    with progress_bar(cfg.progress, total=total, desc="adapt", unit="job") as bar, \
            JobPool(cfg.job_workers, cfg.job_threads, total, on_done=lambda: bar.update(1)) as pool:
        def submit(preset, population, psi, chosen):
            pairs = []
            for variant in chosen:
                params = variant.params  # a late run takes the lr and the prior precision its env's sweeps chose
                if variant in late:
                    chosen = params_of[preset.name]
                    lr = lr_of.get((preset.name, params.finetune_loss), chosen.ot_lr)
                    params = dataclasses.replace(params, ot_lr=lr, bayes_precision=chosen.bayes_precision)
                for job in study_jobs(cfg, preset, population, psi, params, [variant.method], variant.settings):
                    pairs.append((run_key(variant.method, variant.params), job, pool.submit(play, job)))
            return pairs

        sweeps, precisions, lr_of = {}, {}, {}
        for preset, population, psi in envs:  # the sweeps first: the late runs wait for them
            for loss in lr_losses:
                jobs = sweep_jobs(cfg, preset, population, psi, loss)
                sweeps[(preset.name, loss)] = (jobs, [pool.submit(play, job) for job in jobs])
            if precision_late:
                jobs = precision_jobs(cfg, preset, population, psi)
                precisions[preset.name] = (jobs, [pool.submit(play, job) for job in jobs])
        for preset, population, psi in envs:
            done[preset.name] = submit(preset, population, psi, early)
        for preset, population, psi in envs:
            params_of[preset.name] = base
            for loss in lr_losses:  # the study's own loss first: its lr is params_of's
                jobs, futures = sweeps[(preset.name, loss)]
                outcomes = [f.result() for f in futures]
                timing += [job_timing(job, seconds) for job, (_, seconds) in zip(jobs, outcomes)]
                lr_of[(preset.name, loss)], trials = sweep_rows(preset, jobs, outcomes, "ot_lr")
                sweep += trials
            if lr_losses:
                params_of[preset.name] = dataclasses.replace(base, ot_lr=lr_of[(preset.name, lr_losses[0])])
            if preset.name in precisions:
                jobs, futures = precisions[preset.name]
                outcomes = [f.result() for f in futures]
                timing += [job_timing(job, seconds) for job, (_, seconds) in zip(jobs, outcomes)]
                value, trials = sweep_rows(preset, jobs, outcomes, "bayes_precision")
                precision_sweep += trials
                params_of[preset.name] = dataclasses.replace(params_of[preset.name], bayes_precision=value)
            if late:
                done[preset.name] += submit(preset, population, psi, late)
            if base.ask_epsilon:
                jobs = calibration_jobs(cfg, preset, population, psi, params_of[preset.name])
                calibration[preset.name] = [(job, pool.submit(play, job)) for job in jobs]
        finished = {name: [(key, job, future.result()) for key, job, future in triples] for name, triples in done.items()}
        calibrated = {}
        for name, pairs in calibration.items():
            outcomes = [(job, future.result()) for job, future in pairs]
            timing += [job_timing(job, seconds) for job, (_, seconds) in outcomes]
            calibrated[name] = {job.method: thresholds(results[0], base) for job, (results, _) in outcomes}

    rows, compute, switches, asked, asked_summary = [], [], {}, [], []
    for preset, population, psi in envs:
        params = params_of[preset.name]
        results = {}
        for key, job, (outcome, seconds) in finished[preset.name]:
            timing.append(job_timing(job, seconds, served_by(alias, key)))
            for setting, result in zip(job.settings, outcome):
                results.setdefault((key, job.split, setting), []).append(result)
        for name in cfg.protocols:
            for method in protocol_methods(cfg, name):
                for split in base.splits:
                    for setting in cfg.settings:
                        runs = results[(alias[(name, method, setting)], split, setting)]
                        protocol = PROTOCOLS[name].params(params, setting).protocol(setting, method)
                        ident = identity(method, PROTOCOLS[name].params(params, setting))
                        rows += adaptation_rows(preset.name, split, setting, method, runs, protocol.labels, protocol=name,
                                                decisions=preset.horizon, identity=ident)
                        if setting == "nonstationary":
                            how = f"blocks of {protocol.block}" if protocol.block else params.switch
                            share = sum(r.same_mode_share for r in runs) / len(runs)
                            switches[(name, preset.name, split, method)] = (how, share)
                        if name == "ours" and base.ask_epsilon:
                            taus, decisions = calibrated[preset.name][method]
                            warm = protocol.warmup_episodes
                            asked_summary.append({**asking_summary(preset.name, split, setting, method, runs, warm, None,
                                                                   None, decisions), **ident})
                            for epsilon, tau in taus.items():
                                asked += [{**r, **ident} for r in asking_rows(preset.name, split, setting, method, runs,
                                                                               protocol.labels, epsilon, tau)]
                                asked_summary.append({**asking_summary(preset.name, split, setting, method, runs, warm, epsilon,
                                                                       tau, decisions), **ident})
        if not cfg.compute:
            continue
        start = time.perf_counter()
        with intra_op_threads(cfg.job_threads):
            for method in base.methods:
                # the cost of acting is alike however psi was trained
                rack, padding, pretraining = OURS_PSI
                ours = dataclasses.replace(params, psi_rack=rack, psi_padding=padding, psi_pretraining=pretraining)
                checkpoints, model, first = psi.of(ours, method, SWEEP_SPLIT)  # a method's own psi settings stay its own
                compute.append(compute_row(
                    method, population, lambda b, m=method: make_agent(
                        m, preset, b, params=ours, checkpoints=checkpoints, model_config=model, seed=cfg.seed,
                        device="cpu", first_sequence=None if first is None else torch.tensor(first),
                    ), cfg.seed, params.protocol("stationary"), identity=identity(method, ours),
                ))
        timing.append({"env": preset.name, "method": "compute.csv", "seconds": round(time.perf_counter() - start, 2)})
    params = cfg.adapt
    summary = switch_summary(rows, params.switch_episode, switches) if "nonstationary" in cfg.settings else []
    write_csv(out_dir / "adaptation.csv", rows + asked, ADAPTATION_COLUMNS)  # the asking rows last, ask_epsilon set
    write_csv(out_dir / "adaptation_switch.csv", summary, SUMMARY_COLUMNS)
    if cfg.compute:
        write_csv(out_dir / "compute.csv", compute, COMPUTE_COLUMNS)
    write_csv(out_dir / "ot_lr_sweep.csv", sweep, SWEEP_COLUMNS)
    if precision_sweep:
        write_csv(out_dir / "precision_sweep.csv", precision_sweep, PRECISION_COLUMNS)
    figures = adaptation_figures(rows, cfg.settings, out_dir, params.switch_episode)
    if base.ask_epsilon:
        write_csv(out_dir / "asking.csv", asked, ASKING_COLUMNS)
        write_csv(out_dir / "asking_summary.csv", asked_summary, ASKING_SUMMARY_COLUMNS)
        for split in base.splits:
            figure = asking_figure(asked_summary, out_dir / f"asking_{split}.png", split, cfg.settings[0])
            if figure is not None:
                figures[f"asking_{split}"] = figure
    loggers = Loggers(cfg.logger.role("adapt"), out_dir, f"adapt-{'-'.join(p.name for p in cfg.presets)}-seed{cfg.seed}",
                      config=logged_config(cfg))
    for episode, metrics in episode_charts(rows).items():
        loggers.log_charts(metrics, step=episode)
    loggers.log_charts(summary_charts(summary, compute), step=max(base.episodes, 1))
    loggers.log_table("adapt/accuracy", ADAPTATION_COLUMNS, [[r[c] for c in ADAPTATION_COLUMNS] for r in rows])
    if compute:
        loggers.log_table("adapt/compute", COMPUTE_COLUMNS, [[r[c] for c in COMPUTE_COLUMNS] for r in compute])
    if asked_summary:
        loggers.log_table("adapt/asking", ASKING_SUMMARY_COLUMNS, [[r[c] for c in ASKING_SUMMARY_COLUMNS] for r in asked_summary])
    for name, path in figures.items():
        loggers.log_image(f"adapt/{name}", path)
    loggers.close()
    return {"adaptation": rows, "switch": summary, "compute": compute, "sweep": sweep, "timing": timing,
            "precision_sweep": precision_sweep, "asking": asked, "asking_summary": asked_summary}


def _series(r: dict) -> str:
    """A method's series on a dashboard: ``adapt/[<protocol>/]<env>/<split>/<setting>/<method>``."""
    protocol = [r["protocol"]] if r.get("protocol", "ours") != "ours" else []
    return "/".join(["adapt", *protocol, r["env"], r["split"], r["setting"], r["method"]])


def episode_charts(rows: list[dict]) -> dict[int, dict[str, float]]:
    """The adaptation curves as scalars, per scored episode (the step): every method's ``accuracy`` and
    ``accuracy_choice`` in every env x split x setting."""
    out: dict[int, dict[str, float]] = {}
    for r in rows:
        if int(r["episode"]) >= 1:
            for metric in ("accuracy", "accuracy_choice"):
                out.setdefault(int(r["episode"]), {})[f"{_series(r)}/{metric}"] = float(r[metric])
    return dict(sorted(out.items()))


def summary_charts(summary: list[dict], compute: list[dict]) -> dict[str, float]:
    """The switch summary's drop and recovery per method, and each method's compute (FLOPs and latency of a
    decision and of an update), as scalars."""
    out = {}
    for r in summary:
        base = _series({**r, "setting": "nonstationary"})
        out.update({f"{base}/{k}": float(r[k]) for k in ("drop", "recovery", "final")})
    for r in compute:
        out.update({f"compute/{r['env']}/{r['method']}/{k}": float(r[k])
                    for k in ("flops_decision", "flops_update", "latency_decision_us", "latency_update_us")})
    return out
