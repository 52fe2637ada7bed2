"""End to end: the real recipes with tiny overrides, the report, the notebook, reuse and refusal."""

import json
import os
import shutil
from pathlib import Path

import nbformat
import pytest
from matplotlib.image import imread
from nbclient import NotebookClient

import recipe_process

from blrhac_rl.studies.accounting import COMPUTE_COLUMNS
from blrhac_rl.evaluation.adaptation import ADAPTATION_COLUMNS
from blrhac_rl.evaluation.zero_shot import TABLE_COLUMNS
from blrhac_rl.report.report import RESULT_FILES, load_results, write_report
from blrhac_rl.report.tables import read_csv

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "env=small", "scale=quick", "seed=0", "backbones=[shallow_linear,transformer]",
    "model.d_model=16", "model.history=8", "train.max_steps=20", "train.eval_interval=10", "train.eval_windows=64",
    "adapt.num_people=8", "adapt.episodes=4", "adapt.switch_episode=2", "adapt.ot_batch=4", "adapt.sweep_people=3",
    "logger.backends=[wandb,csv]", "logger.log_env_packages=false", "progress=false", "workers=1",
]


def run_recipe(name, *args, cwd):
    return recipe_process.run_recipe(name, *args, cwd=cwd, env={**os.environ, "WANDB_MODE": "offline"})


#: The tests of the module fixture ``reproduced`` run in one pytest-xdist worker, so it is built once.
ONE_WORKER = pytest.mark.xdist_group("reproduced")


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reproduce")
    out = tmp / "out"
    proc = run_recipe("reproduce.py", *TINY, f"out_dir={out}", cwd=tmp)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out, proc


@ONE_WORKER
def test_reproduce_writes_every_artifact(reproduced):
    out, proc = reproduced
    for name in ("report.md", "zero_shot.csv", "zero_shot.md", "adaptation.csv", "adaptation_switch.csv",
                 "compute.csv", "adaptation_stationary.png", "adaptation_nonstationary.png", "config.json",
                 "adaptation_stationary_variants.png", "ot_lr_sweep.csv", "evidence_population.csv",
                 "evidence_linear_alpha.csv", "evidence_authors_switch.csv"):
        assert (out / name).is_file(), name
    zero_shot = read_csv(out / "zero_shot.csv")
    assert set(TABLE_COLUMNS) <= set(zero_shot[0])
    assert {(r["backbone"], r["head"]) for r in zero_shot} >= {("transformer", "prior"), ("shallow_linear", "no_prior"), ("random", "-"), ("population_mean", "-")}
    assert {r["split"] for r in zero_shot} == {"test", "test_far"}
    adaptation = read_csv(out / "adaptation.csv")
    assert list(adaptation[0])[: len(ADAPTATION_COLUMNS)] == list(ADAPTATION_COLUMNS)
    assert {r["method"] for r in adaptation} == {"linear", "blrhac", "online_transformer", "blrhac_once", "blrhac_every_step"}
    assert {r["setting"] for r in adaptation} == {"stationary", "nonstationary"}
    assert sorted({int(r["episode"]) for r in adaptation}) == [0, 1, 2, 3, 4]  # the warm-up is episode 0
    switch = read_csv(out / "adaptation_switch.csv")
    assert {r["switch"] for r in switch} == {"random"} and all(0 <= float(r["same_mode_share"]) <= 1 for r in switch)
    theirs = {(r["method"], r["protocol"]): r for r in read_csv(out / "evidence_authors_switch.csv")}
    assert set(theirs) == {(m, p) for m in ("blrhac", "linear") for p in ("ours", "authors_alpha", "authors_warm_start", "authors")}
    for method in ("blrhac", "linear"):  # the evidence's "ours" rows are the study's own runs
        study = next(r for r in switch if r["method"] == method and r["split"] == "test")
        assert float(theirs[(method, "ours")]["drop"]) == pytest.approx(float(study["drop"]), abs=1e-6)
    assert theirs[("blrhac", "authors")]["drop"] != theirs[("blrhac", "ours")]["drop"]
    sweep = read_csv(out / "ot_lr_sweep.csv")
    assert [float(r["ot_lr"]) for r in sweep] == [1e-2, 1e-3, 1e-4, 1e-5] and [r["chosen"] for r in sweep].count("True") == 1
    compute = {r["method"]: r for r in read_csv(out / "compute.csv")}
    assert set(COMPUTE_COLUMNS) <= set(next(iter(compute.values())))
    assert float(compute["online_transformer"]["flops_update"]) > 1e5 * max(1.0, float(compute["blrhac"]["flops_update"]))
    assert float(compute["blrhac"]["flops_update_dense"]) == 2 * 5 * 5
    # psi in the decision cost, amortised over warm-up + 4 episodes of 5 decisions
    shares = {m: float(r["psi_share"]) for m, r in compute.items()}
    assert shares == {"linear": 0.0, "blrhac": 5 / 25, "blrhac_once": 1 / 25, "blrhac_every_step": 1.0, "online_transformer": 1.0}
    bl = compute["blrhac"]
    assert float(bl["flops_decision"]) == pytest.approx(float(bl["flops_policy"]) + 0.2 * float(bl["flops_psi"]), rel=1e-5)  # CSV keeps 6 digits
    report = (out / "report.md").read_text()
    for needle in ("Table 1", "beside the paper", "0.729 / 0.771", "adaptation_nonstationary.png", "At the switch BLR-HAC drops least",
                   "FlopCounterMode", "holds in", "Where we differ from the paper", "identical decisions: yes"):
        assert needle in report, needle
    # the headline: Table 1's two prior cells under the authors' protocol and their padding alone, trained by this
    # run; their rows follow ours in zero_shot.csv (their models' rows only), marked by the protocol column
    blocks = list(dict.fromkeys(r["protocol"] for r in zero_shot))
    assert blocks == ["ours", "authors", "authors_history_padding"]
    for protocol in blocks[1:]:
        assert {(r["backbone"], r["head"]) for r in zero_shot if r["protocol"] == protocol} == {
            ("transformer", "prior"), ("shallow_linear", "prior")}
    assert "## Headline: why our Table 1 differs from the paper's" in report
    assert "| small | Transformer/prior | 0.771 |" in report and "| small | ShallowLinear/prior | 0.665 |" in report
    assert "their history padding shows the model each episode's first answer; worth " in report.lower()
    assert "This run measured why (the headline above)" in report or "Our prior heads score below" not in report
    assert "Claims under the authors' protocol" not in report  # two cells are no Table 1 of theirs
    # every count of episodes is the run's (adapt.episodes=4 after 1 warm-up episode), not the paper's 20
    for needle in ("Episodes 1–4 after 1 warm-up episode", "accuracy at episode 1 and 4, and the mean over episodes 1–4",
                   "| episode 1 | episode 4 | mean 1–4 |", "over 4 episodes at a tiny fraction", "(1 warm-up + 4 episodes)",
                   # and the budget is this run's config (scale quick, train.max_steps=20, model.d_model=16)
                   "pretrained on 20 episodes per train person for at most 20 steps of batch 128 (d_model 16, 2 "
                   "transformer layers)"):
        assert needle in report, needle
    for stale in ("Episodes 1–20", "episode 20", "mean 1–20", "over 20 episodes", "warm-up + 20 episodes", "first suspect"):
        assert stale not in report, stale
    assert list(out.rglob("offline-run-*")), "no wandb offline run written"
    empty = [p for p in out.rglob("*") if p.name in ("scalars", "texts", "videos") and not any(p.iterdir())]
    assert not empty, f"the csv logger left empty folders: {empty}"
    assert "wrote" in proc.stdout


def drawn_by_the_study(out: Path) -> list[Path]:
    """The adaptation figures of a one-seed reproduction, each checked to be the adaptation study's (drawn from its
    rows at full precision): older than the evidence stage's CSV, written after the study and before the report."""
    figures = sorted(out.glob("adaptation_*.png"))
    evidence = (out / "evidence_linear_alpha.csv").stat().st_mtime_ns
    assert figures and all(p.stat().st_mtime_ns < evidence for p in figures), "the report drew them again"
    return figures


@ONE_WORKER
def test_a_one_seed_report_keeps_its_studys_figures_which_are_what_it_would_draw(reproduced, tmp_path):
    out, _ = reproduced
    figures = drawn_by_the_study(out)
    assert {p.name for p in figures} >= {"adaptation_stationary.png", "adaptation_nonstationary_variants.png"}
    copy = tmp_path / "results"  # the result tables alone: the report draws every figure itself
    copy.mkdir()
    for name in RESULT_FILES.values():
        if (out / name).is_file():
            shutil.copy(out / name, copy / name)
    write_report(copy, {0: load_results(copy)}, switch_after=2)
    for figure in figures:  # the CSV's 6 digits against the study's floats move a few antialiased pixels, no more
        ours, redrawn = imread(figure), imread(copy / figure.name)
        assert ours.shape == redrawn.shape, figure.name
        moved = (abs(ours - redrawn) > 0.05).any(-1).mean()  # a method's curve and band left out: 0.1 of the pixels
        assert moved < 1e-4, (figure.name, moved)


@ONE_WORKER
def test_rerun_reuses_and_other_config_is_refused(reproduced, tmp_path):
    out, _ = reproduced
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")}
    again = run_recipe("reproduce.py", *TINY, f"out_dir={out}", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")} == before, "models were retrained"
    other = run_recipe("reproduce.py", *[a for a in TINY if not a.startswith("seed=")], "seed=1", f"out_dir={out}", cwd=tmp_path)
    assert other.returncode != 0 and "another config" in other.stderr
    assert json.loads((out / "config.json").read_text())["seed"] == 0


@ONE_WORKER
def test_worker_processes_never_change_a_result(reproduced, tmp_path):
    """The reproduction's protocol runs in 2 spawned worker processes (the default on a 2-core machine) give
    byte-identical tables (compute.csv times latencies, so only its FLOP columns count); its models are reused
    (Table 1's pretrainings in workers: ``test_zero_shot_recipe``), and timing.json says how long each stage,
    pretraining and protocol job took."""
    out, _ = reproduced
    other = tmp_path / "out"
    shutil.copytree(out / "small", other / "small")
    proc = run_recipe("reproduce.py", *[a for a in TINY if a != "workers=1"], "workers=2", f"out_dir={other}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-4000:]
    for name in ("zero_shot.csv", "adaptation.csv", "adaptation_switch.csv", "ot_lr_sweep.csv", "evidence_linear_alpha.csv"):
        assert (other / name).read_bytes() == (out / name).read_bytes(), name
    flops = [c for c in COMPUTE_COLUMNS if c.startswith(("flops", "psi_share"))]
    assert [[r[c] for c in flops] for r in read_csv(other / "compute.csv")] == [[r[c] for c in flops] for r in read_csv(out / "compute.csv")]
    timing = json.loads((other / "timing.json").read_text())
    assert set(timing["stages"]) == {"generate", "pretrain + Table 1", "adaptation", "evidence",
                                     "evidence: the authors' switch settings", "report"}
    assert len(timing["pretraining"]) == 8 and all(s > 0 for s in timing["pretraining"].values())  # 4 + the headline's 4
    assert {"small/transformer-prior-first_step", "small/shallow_linear-prior-first_step-first_sequence_rack-authors_future"} <= set(timing["pretraining"])
    jobs = {(j["method"], j.get("split")) for j in timing["jobs"]}
    assert ("online_transformer", "eval") in jobs and ("blrhac", "test_far") in jobs and ("compute.csv", None) in jobs
    assert timing["total_s"] >= sum(timing["stages"].values()) * 0.99


SEEDS_TINY = [a for a in TINY if not a.startswith(("seed=", "backbones="))] + [
    "backbones=[transformer]", "heads=[prior]", "adapt.methods=[linear,blrhac,blrhac_bayes]", "setting=stationary",
    "adapt.ask_epsilon=[0.1]",
]


@ONE_WORKER
def test_several_seeds_one_report_and_adding_a_seed_reuses_the_others(reproduced, tmp_path):
    out = tmp_path / "seeds"
    first = run_recipe("reproduce.py", *SEEDS_TINY, "seeds=[1]", f"out_dir={out}", cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    before = {p: p.stat().st_mtime_ns for p in (out / "seed1").rglob("*.pt")}
    both = run_recipe("reproduce.py", *SEEDS_TINY, "seeds=[0,1]", f"out_dir={out}", cwd=tmp_path)
    assert both.returncode == 0, both.stderr[-3000:]
    assert {p: p.stat().st_mtime_ns for p in (out / "seed1").rglob("*.pt")} == before, "seed 1 was retrained"
    assert json.loads((out / "seed0" / "config.json").read_text())["seed"] == 0
    assert "seed" not in json.loads((out / "config.json").read_text())
    rows = read_csv(out / "adaptation_seeds.csv")
    assert {r["seeds"] for r in rows} == {"2"} and all(len(r["accuracy_per_seed"].split()) == 2 for r in rows)
    report = (out / "report.md").read_text()
    assert "2 seeds" in report and "/2 seeds" in report and "95% CI over seeds" in report
    # the posterior and asking over the seeds: the report's "Beyond the paper" section
    assert "## Beyond the paper: a posterior over θ̂, and asking when unsure" in report
    assert "| small | test | blrhac_bayes | 0.10 |" in report and "Prior precision chosen on the **eval** split" in report
    assert "**Regret over the first 5 corrections**" in report and "| regret per decision | censored |" in report
    assert (out / "seed0" / "asking_summary.csv").is_file() and (out / "seed1" / "precision_sweep.csv").is_file()
    # a single-seed out_dir is not a multi-seed one: refused, nothing overwritten
    single, _ = reproduced
    stamp = (single / "report.md").stat().st_mtime_ns
    refused = run_recipe("reproduce.py", *SEEDS_TINY, "seeds=[0,1]", f"out_dir={single}", cwd=tmp_path)
    assert refused.returncode != 0 and "another config" in refused.stderr
    assert (single / "report.md").stat().st_mtime_ns == stamp and not (single / "seed0").exists()


@pytest.mark.parametrize("args, match", [
    (["seeds=[]"], "seeds: expected at least one seed"),
    (["seeds=[0,2,0]"], "seeds: expected distinct seeds"),
    (["adapt.warmup_episodes=-1"], "adapt.warmup_episodes"),
    (["adapt.schedule=sometimes"], "adapt.schedule"),
    (["adapt.switch=nearest"], "adapt.switch"),
    (["adapt.lr=0"], "adapt.lr"),
    (["adapt.switch_episode=4"], "switch_episode"),
    (["env=attic"], "unknown preset"),
    (["adapt.methods=[linear,oracle]"], "adapt.methods"),
])
def test_bad_input_fails_before_writing(tmp_path, args, match):
    out = tmp_path / "out"
    proc = run_recipe("reproduce.py", *TINY, *args, f"out_dir={out}", cwd=tmp_path)
    assert proc.returncode != 0 and match in proc.stderr, proc.stderr[-2000:]
    assert not out.exists()


@ONE_WORKER
def test_notebook_runs_on_the_reproduction(reproduced, monkeypatch):
    out, _ = reproduced
    monkeypatch.setenv("BLRHAC_RESULTS", str(out))
    nb = nbformat.read(ROOT / "notebooks" / "results.ipynb", as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "figures were not shown"
    assert any("zero-shot rows" in "".join(o.get("text", "")) for o in outputs)


@pytest.mark.cost(18)
def test_protocol_both_reports_every_claim_under_both_protocols_and_the_authors_scores(tmp_path):
    """``reproduce.py protocol=both`` (one model, three methods): Table 1's attribution, each adaptation claim under
    ours and the authors' protocol, the switch claim by their episode accuracy (fact 5), the drops under every
    protocol and the Online Transformer under the authors' padding (fact 1), its psi shown each episode's first
    label."""
    out = tmp_path / "both"
    args = [a for a in TINY if not a.startswith("backbones=")] + [
        "backbones=[transformer]", "heads=[prior]", "adapt.methods=[linear,blrhac,online_transformer]", "protocol=both",
        "logger.backends=[csv]", "adapt.splits=[test]",
    ]
    proc = run_recipe("reproduce.py", *args, f"out_dir={out}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-4000:]
    zero_shot = read_csv(out / "zero_shot.csv")
    assert {r["protocol"] for r in zero_shot} >= {"ours", "authors", "authors_history_padding", "authors_rack"}
    switch = {(r["protocol"], r["method"]): r for r in read_csv(out / "adaptation_switch.csv") if r["split"] == "test"}
    assert switch[("authors", "online_transformer")]["drop_authors"] == switch[("authors", "online_transformer")]["drop"]
    assert switch[("authors", "blrhac")]["drop_authors"] != switch[("authors", "blrhac")]["drop"]
    report = (out / "report.md").read_text()
    for claim in ("BLR-HAC tracks the Online Transformer over 4 episodes at a tiny fraction of the update compute.",
                  "At the switch BLR-HAC drops least."):
        for protocol in ("ours", "authors"):
            assert f"**{claim}** (protocol {protocol}) **Holds in" in report, (claim, protocol)
    for protocol in ("ours", "authors"):  # one env: whether the gap grows with env size cannot be checked
        assert (f"**BLR-HAC and the Online Transformer start above Linear, and the gap grows with env size.** (protocol "
                f"{protocol}) **Not checkable") in report, protocol
    assert "## Headline: why our Table 1 differs from the paper's" in report  # protocol=both has the headline's rows
    assert "scored as their evaluators score: `accuracy_authors`" in report
    assert {p.name for p in drawn_by_the_study(out)} >= {"adaptation_stationary_authors.png", "adaptation_nonstationary.png"}
    assert ("| env | method | ours | authors | authors_history_padding | authors_rack | authors_warm_start | "
            "authors_switch_alpha | authors_switch_schedule | authors_ot_acting | authors_theta_index | authors_stationary_schedule | "
            "authors_finetune_loss | authors_theta_loss | authors, their score |") in report
    assert "The Online Transformer and each episode's first label" in report
    assert "Stationary curves (Fig. 3), `test`" in report and "| small | blrhac |" in report
    assert "| authors_history_padding | small | stationary |" in report and "| authors | small | nonstationary |" in report
    # the adaptation study's psi with the authors' padding, rack or both are Table 1's models of those protocols
    timing = json.loads((out / "timing.json").read_text())
    assert set(timing["pretraining"]) == {f"small/transformer-prior{v}" for v in (
        "", "-first_step", "-first_sequence_rack", "-authors_future", "-first_step-first_sequence_rack-authors_future")}
    # timing.json names the protocols each study job serves: the Online Transformer's runs of ours, of the
    # authors' padding, of their rack, of their theta loss (each reads another psi), of their acting and of their
    # fine-tuning loss are six; Linear's one run serves them all
    jobs = timing["jobs"]
    served = {}
    for job in jobs:
        if "protocols" in job:
            served.setdefault((job["method"], job["split"], job["settings"]), []).append(set(job["protocols"].split("+")))
    ot = served[("online_transformer", "test", "stationary+nonstationary")]
    own = {"ours", "authors_rack", "authors_history_padding", "authors_ot_acting", "authors_finetune_loss", "authors_theta_loss"}
    assert len(ot) == 6 and any("ours" in s for s in ot) and all(len(s & own) == 1 for s in ot)
    assert any(own <= s for s in served[("linear", "test", "stationary+nonstationary")])
    assert {"authors_theta_loss"} in served[("blrhac", "test", "stationary+nonstationary")]  # its psi of its own
    assert all("protocols" not in j for j in jobs if j.get("split") == "eval")  # the lr sweep serves none
    # the lr is swept under our loss and under theirs (fact 13), on the same eval people; each loss's runs take
    # the lr of its own sweep
    sweep = read_csv(out / "ot_lr_sweep.csv")
    assert sorted((r["finetune_loss"], float(r["ot_lr"])) for r in sweep) == sorted(
        (loss, lr) for loss in ("bc_mean", "authors_sum") for lr in (1e-2, 1e-3, 1e-4, 1e-5))
    chosen = {r["finetune_loss"]: float(r["ot_lr"]) for r in sweep if r["chosen"] == "True"}
    assert set(chosen) == {"bc_mean", "authors_sum"} and len({r["people"] for r in sweep}) == 1
    assert f"small seed 0: {chosen['bc_mean']:g}; small under their loss (`authors_sum`) seed 0: {chosen['authors_sum']:g}." in report
    lrs = {tuple(sorted(j["protocols"].split("+"))): float(j["ot_lr"]) for j in jobs
           if j["method"] == "online_transformer" and "protocols" in j}
    for served_protocols, lr in lrs.items():
        theirs = "authors" in served_protocols or "authors_finetune_loss" in served_protocols
        assert lr == chosen["authors_sum" if theirs else "bc_mean"], served_protocols
