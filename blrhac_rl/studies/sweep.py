"""Sweep summaries: the jobs of one hydra multirun in one table, and the best setting per method on the eval split.

A sweep dir is what ``--multirun`` wrote (``hydra.sweep.dir``, marked by hydra's ``multirun.yaml``); each job is
the top-most folder below it holding a ``config.json`` (its recorded result fields) and its results:
``metrics.json`` (pretrain.py: the best eval-split accuracy) or ``adaptation.csv`` (adapt.py: the mean accuracy
over the scored episodes, per env x split x setting x method). The sweep's *parameters* are the recorded fields
that differ between jobs. A choice is made on the eval split only (as for ``adapt.ot_lr``): per env x setting x
method, the candidates are the jobs that ran it, told apart by the parameters that vary among them except the
seed; each candidate's accuracy is its mean over seeds, and :func:`~.adaptation_study.choose_on_eval` picks.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from statistics import mean
from typing import Any

import yaml

from ..errors import ConfigError
from ..evaluation.stats import mean_ci
from ..report.sweep import SweepPoint, sweep_figure, sweep_markdown
from ..report.tables import read_csv, write_csv, write_text
from ..training.logger import Loggers
from .adaptation_study import choose_on_eval
from .config import SWEEP_SPLIT, SummarizeConfig

#: hydra's sweeper writes it into every sweep dir: what makes a folder a sweep dir.
SWEEP_MARKER = "multirun.yaml"
#: Recorded fields that differ between jobs without being swept (the dataset's digest follows the seed).
NOT_PARAMETERS = ("data",)
#: what a row is: an env x split x setting x method, and the method's identity (psi's pretraining loss, its
#: online rule), so jobs that differ in a loss or a rule are arms side by side, never candidates of one choice
KEY_COLUMNS = ("env", "split", "setting", "method", "loss", "update")
SUMMARY_COLUMNS = ("job", "env", "split", "setting", "method", "accuracy", "chosen", "loss", "update")
FILES = ("summary.csv", "summary.md", "summary.png")


def check_sweep_dir(sweep_dir: str | Path) -> Path:
    """``sweep_dir`` if it is a multirun's folder, else a one-line error naming ``sweep_dir``."""
    path = Path(sweep_dir)
    if not (path / SWEEP_MARKER).is_file():
        what = "does not exist" if not path.exists() else f"holds no {SWEEP_MARKER}"
        raise ConfigError(
            f"sweep_dir: expected the folder of a --multirun run (hydra.sweep.dir, e.g. results/sweeps/<recipe>-<time>), "
            f"but {path} {what}"
        )
    return path


def find_jobs(sweep_dir: Path) -> list[Path]:
    """The jobs' folders: the top-most ones holding ``config.json`` (models inside an adapt job are not jobs)."""
    jobs = []
    for config in sorted(sweep_dir.rglob("config.json"), key=lambda p: (len(p.parts), p)):
        job = config.parent
        parts = job.relative_to(sweep_dir).parts
        if any(p.startswith(".") for p in parts) or any(job.is_relative_to(j) for j in jobs):
            continue
        jobs.append(job)
    return jobs


def job_results(job: Path) -> list[dict[str, Any]] | None:
    """One row per env x split x setting x method of a finished job; None while it has no results."""
    if (job / "metrics.json").is_file():
        metrics = json.loads((job / "metrics.json").read_text())
        config = json.loads((job / "config.json").read_text())
        model = f"{config['model']['backbone']}-{config['model']['head']}"
        return [{"env": config["env"]["name"], "split": SWEEP_SPLIT, "setting": "pretrain", "method": model,
                 "loss": config.get("loss", "bc"), "update": "-", "accuracy": float(metrics["best_eval_accuracy"])}]
    if (job / "adaptation.csv").is_file():
        scored: dict[tuple, list[float]] = {}
        for r in read_csv(job / "adaptation.csv"):
            if int(r["episode"]) >= 1 and not r.get("ask_epsilon"):  # the agents' own accuracy, without asking
                scored.setdefault(tuple(r.get(k) or "-" for k in KEY_COLUMNS), []).append(float(r["accuracy"]))
        return [{**dict(zip(KEY_COLUMNS, key)), "accuracy": mean(acc)} for key, acc in scored.items()]
    return None


def flatten(record: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested config fields as dotted names (``optim.lr``); lists as their JSON text."""
    flat = {}
    for key, value in record.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = json.dumps(value) if isinstance(value, list) else value
    return flat


def varying(configs: list[dict[str, Any]]) -> list[str]:
    """The fields whose values differ between ``configs`` (in the order of the first)."""
    names = list(dict.fromkeys(k for c in configs for k in c))
    return [n for n in names if n not in NOT_PARAMETERS and len({json.dumps(c.get(n)) for c in configs}) > 1]


def _order(value: Any) -> tuple:
    """A sort and tie-break key over one parameter's values (numbers by size, anything else by its text)."""
    return (1, value, "") if isinstance(value, (int, float)) and not isinstance(value, bool) else (0, 0, str(value))


def candidates(rows: list[dict[str, Any]], params: dict[str, dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    """Per env x split x setting x method: its candidates, told apart by the parameters that vary among the jobs
    that ran it (the seed aside), each with its rows and their mean accuracy over seeds."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in KEY_COLUMNS), []).append(r)
    out = {}
    for key, mine in groups.items():
        names = [n for n in varying([params[r["job"]] for r in mine]) if n != "seed"]
        by_setting: dict[str, list[dict]] = {}
        for r in mine:
            by_setting.setdefault(json.dumps([params[r["job"]].get(n) for n in names]), []).append(r)
        out[key] = sorted(
            ({"values": {n: params[runs[0]["job"]].get(n) for n in names}, "runs": runs,
              "accuracy": mean(r["accuracy"] for r in runs)} for runs in by_setting.values()),
            key=lambda c: tuple(_order(v) for v in c["values"].values()),
        )
    return out


def choose(groups: dict[tuple, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per env x setting x method run on the eval split: the chosen candidate; its rows are marked ``chosen``."""
    chosen = []
    for (env, split, setting, method, loss, update), cands in groups.items():
        if split != SWEEP_SPLIT:
            continue
        best = choose_on_eval(cands, lambda c: tuple(_order(v) for v in c["values"].values()))
        for r in best["runs"]:
            r["chosen"] = True
        chosen.append({"env": env, "setting": setting, "method": arm(method, loss, update), "chosen": best["values"],
                       "accuracy": best["accuracy"], "seeds": len(best["runs"]), "candidates": len(cands)})
    return chosen


def arm(method: str, loss: str, update: str) -> str:
    """A row's method as a summary names it: with its psi's loss and its rule where they are not the defaults."""
    extra = []
    if loss not in ("-", "bc"):
        extra.append(f"loss={loss}")
    if update not in ("-", "perceptron"):
        extra.append(f"update={update}")
    return method + (f" ({', '.join(extra)})" if extra else "")


def summarize_sweep(cfg: SummarizeConfig) -> dict[str, Any]:
    """Write ``summary.csv``, ``summary.md`` and ``summary.png`` into the sweep dir; log the table to wandb in
    the sweep's group (the dir's name unless ``logger.group``)."""
    sweep_dir = check_sweep_dir(cfg.sweep_dir)
    recipe = (yaml.safe_load((sweep_dir / SWEEP_MARKER).read_text()) or {}).get("hydra", {}).get("job", {}).get("name", "?")
    jobs = find_jobs(sweep_dir)
    results = {job.relative_to(sweep_dir).as_posix(): job_results(job) for job in jobs}
    finished = {name: r for name, r in results.items() if r is not None}
    if not finished:
        raise ConfigError(
            f"sweep_dir: {sweep_dir} holds no finished job (no job folder with config.json and metrics.json or "
            "adaptation.csv); wait for the sweep to finish, or pass the sweep dir of a pretrain.py / adapt.py multirun"
        )
    params = {name: flatten(json.loads((sweep_dir / name / "config.json").read_text())) for name in finished}
    names = [n for n in varying(list(params.values())) if n not in KEY_COLUMNS]  # a loss is a row's identity column
    rows = [{"job": name, **{n: params[name].get(n) for n in names}, **r, "chosen": False}
            for name, job_rows in finished.items() for r in job_rows]
    groups = candidates(rows, params)
    chosen = choose(groups)
    columns = ["job", *names, *SUMMARY_COLUMNS[1:]]
    write_csv(sweep_dir / "summary.csv", rows, columns)
    unfinished = sorted(set(results) - set(finished))
    write_text(sweep_dir / "summary.md", sweep_markdown(sweep_dir.name, recipe, names, rows, columns, chosen, unfinished))
    points = [SweepPoint(f"{env} {setting}", split, arm(method, loss, update), values_label(c["values"]), c["accuracy"],
                         any(r["chosen"] for r in c["runs"]), *seed_interval([r["accuracy"] for r in c["runs"]]))
              for (env, split, setting, method, loss, update), cands in groups.items() for c in cands]
    sweep_figure(points, sweep_dir / "summary.png", f"sweep {sweep_dir.name} ({recipe}.py)")
    loggers = Loggers(cfg.logger_for(sweep_dir), sweep_dir, f"summarize-{sweep_dir.name}")
    loggers.log_table("sweep/summary", columns, [[r[c] for c in columns] for r in rows])
    loggers.log_image("sweep/summary", sweep_dir / "summary.png")
    loggers.close()
    return {"rows": rows, "chosen": chosen, "parameters": names, "unfinished": unfinished,
            "files": [sweep_dir / f for f in FILES]}


def seed_interval(values: list[float]) -> tuple[float, float]:
    """The 95% t-interval over a candidate's seeds (nan with one seed: no interval to draw)."""
    if len(values) < 2:
        return float("nan"), float("nan")
    _, low, high = mean_ci(values)
    return low, high


def values_label(values: dict[str, Any]) -> str:
    """``adapt.lr=5`` for a candidate's parameters (``-`` when nothing varies)."""
    return ", ".join(f"{n}={_short(v)}" for n, v in values.items()) or "-"


def _short(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) and math.isfinite(value) else str(value)
