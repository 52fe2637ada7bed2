"""The docs' generated tables against their evidence (blrhac_rl.report.docs_tables, recipes/docs_tables.py): an
edited evidence CSV makes the check fail, a hand edit of evidence is refused, extra columns are tolerated and
rows a generator cannot tell apart are refused."""

import csv
import json
import shutil
from pathlib import Path

import pytest

from blrhac_rl.errors import ConfigError
from blrhac_rl.report.docs_tables import (
    DOCS_TABLES, EVIDENCE_DIR, TABLE1_SEEDS, add_evidence, index, load_evidence, regenerate_page, sha256, update,
)
from recipe_process import run_recipe

ROOT = Path(__file__).resolve().parents[2]
COMMIT = "0" * 40


@pytest.fixture
def repo(tmp_path):
    """A copy of the pages and their evidence."""
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    return tmp_path


def _rewrite(path: Path, edit) -> None:
    """Apply ``edit(rows, fields) -> fields`` to a CSV, keeping its format; refresh its sha256 in source.json
    (as a new run's evidence would be)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows, fields = list(reader), list(reader.fieldnames)
    fields = edit(rows, fields) or fields
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    source_path = path.parent / "source.json"
    source = json.loads(source_path.read_text())
    source["files"][path.name] = sha256(path)
    source_path.write_text(json.dumps(source))


def _bump_transformer_prior(rows, fields):
    for r in rows:
        if (r["protocol"], r["env"], r["backbone"], r["head"], r["split"], r["regime"]) == (
            "ours", "small", "transformer", "prior", "test", "zero_shot"
        ):
            r["accuracy_choice"] = f"{float(r['accuracy_choice']) + 0.05:.6g}"


def test_an_edited_evidence_csv_makes_the_check_fail(repo):
    assert run_recipe("docs_tables.py", "--check", "--root", str(repo), cwd=ROOT).returncode == 0
    _rewrite(repo / EVIDENCE_DIR / TABLE1_SEEDS[0] / "zero_shot.csv", _bump_transformer_prior)
    done = run_recipe("docs_tables.py", "--check", "--root", str(repo), cwd=ROOT)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "stale: README.md: table table1_headline" in done.stdout
    assert "stale: docs/reproduction.md: table table1_attribution" in done.stdout
    assert "figure table1_prior" in done.stdout
    before = (repo / "README.md").read_text()
    assert run_recipe("docs_tables.py", "--root", str(repo), cwd=ROOT).returncode == 0  # regenerate
    assert (repo / "README.md").read_text() != before
    assert run_recipe("docs_tables.py", "--check", "--root", str(repo), cwd=ROOT).returncode == 0


def test_evidence_edited_by_hand_is_refused(repo):
    path = repo / EVIDENCE_DIR / TABLE1_SEEDS[0] / "zero_shot.csv"
    path.write_text(path.read_text() + "\n")  # one byte more: not the run's file
    done = run_recipe("docs_tables.py", "--check", "--root", str(repo), cwd=ROOT)
    assert done.returncode == 2
    assert "zero_shot.csv: its sha256 differs from source.json's" in done.stderr


def test_extra_columns_change_nothing_and_an_unseen_identity_is_refused(repo):
    names = [name for seed in TABLE1_SEEDS for name in ((seed,) if isinstance(seed, str) else seed)]
    for name in names:
        _rewrite(repo / EVIDENCE_DIR / name / "zero_shot.csv", lambda rows, fields: (
            [r.update(loss="bc") for r in rows], [*fields, "loss"])[1])
    assert update(repo, check=True) == []
    path = repo / EVIDENCE_DIR / names[1] / "zero_shot.csv"
    _rewrite(path, lambda rows, fields: rows.extend({**r, "loss": "other"} for r in list(rows)))
    with pytest.raises(ConfigError, match=r"zero_shot.csv: two rows with .*they differ in .*'loss'"):
        update(repo, check=True)


def test_source_json_must_say_what_made_the_files(repo, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "table.csv").write_text("a,b\n1,2\n")
    folder = add_evidence(repo, "toy", run, ["table.csv"], "python make.py", COMMIT, load="0.5")
    source = json.loads((folder / "source.json").read_text())
    assert source["files"] == {"table.csv": sha256(run / "table.csv")} and source["commit"] == COMMIT
    assert load_evidence(repo, "toy").rows("table.csv") == [{"a": "1", "b": "2"}]
    with pytest.raises(ConfigError, match="exists; evidence is never overwritten"):
        add_evidence(repo, "toy", run, ["table.csv"], "python make.py", COMMIT, load="0.5")
    with pytest.raises(ConfigError, match="--commit: expected 40 hex digits"):
        add_evidence(repo, "toy2", run, ["table.csv"], "python make.py", "abc", load="0.5")
    with pytest.raises(ConfigError, match="--load / --notes"):
        add_evidence(repo, "toy2", run, ["table.csv"], "python make.py", COMMIT)
    source.pop("commit")
    (folder / "source.json").write_text(json.dumps(source))
    with pytest.raises(ConfigError, match=r"toy/source.json: expected the fields .* missing \['commit'\]"):
        load_evidence(repo, "toy")
    (run / "extra.csv").write_text("x\n1\n")
    shutil.copy(run / "extra.csv", folder / "extra.csv")
    source["commit"] = COMMIT
    (folder / "source.json").write_text(json.dumps(source))
    with pytest.raises(ConfigError, match=r"\['extra.csv'\] are not listed in source.json"):
        load_evidence(repo, "toy")


def test_markers_must_pair_and_name_a_generator(repo):
    with pytest.raises(ConfigError, match="page.md: docs-table markers must come in pairs"):
        regenerate_page(repo, "<!-- docs-table: table1_headline -->\nno end\n", "page.md")
    with pytest.raises(ConfigError, match="docs-table marker: unknown docs table 'nope'"):
        regenerate_page(repo, "<!-- docs-table: nope -->\n<!-- /docs-table: nope -->\n", "page.md")
    assert "table1_headline" in DOCS_TABLES


def test_index_refuses_rows_it_cannot_tell_apart():
    rows = [{"protocol": "ours", "env": "small", "x": "1"}, {"env": "small", "x": "2"}]  # no protocol column: ours
    with pytest.raises(ConfigError, match=r"t.csv: two rows with \{'protocol': 'ours', 'env': 'small'\} .*\['x'\]"):
        index(rows, ("protocol", "env"), "t.csv")
    assert index(rows[:1], ("protocol", "env"), "t.csv") == {("ours", "small"): rows[0]}
