"""The front door: the README's shape, its two commands, its library example (run here), the docs site built
with ``mkdocs build --strict``, and every generated table and figure against its committed evidence."""

import contextlib
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from blrhac_rl.report.docs_tables import update

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _section(text: str, heading: str) -> str:
    """The body of the ``## heading`` section of ``text``."""
    match = re.search(rf"^## {re.escape(heading)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert match, f"README.md has no section '## {heading}'"
    return match.group(1)


def _code_blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", text, re.S | re.M)


def test_the_readme_is_short_and_puts_the_commands_the_results_and_where_to_add_first():
    lines = README.split("\n")
    assert len(lines) <= 250, f"README.md has {len(lines)} lines"
    long = [i + 1 for i, line in enumerate(lines) if len(line) > 200]
    assert not long, f"README.md lines over 200 characters: {long}"
    headings = [line[3:] for line in lines if line.startswith("## ")]
    assert headings[:3] == ["The two commands", "Results summary", "Where to add a component"], headings
    required = ["The two commands", "Results summary", "Recipes", "Using the pieces as a library", "Documentation"]
    assert [h for h in headings if h in required] == required  # the order


def test_ci_runs_exactly_the_readmes_test_command():
    commands = [block.strip().split("\n")[-1] for block in _code_blocks(_section(README, "The two commands"), "bash")]
    assert len(commands) == 2, commands
    main_job, tests = commands
    assert main_job == 'pip install torch==2.13.0 -e . && python recipes/reproduce.py env=small scale=quick'
    assert tests == "scripts/test.sh"
    ci = [line for line in (ROOT / ".ci/run").read_text().split("\n") if line and not line.startswith(("#", "set ", "cd "))]
    assert ci == [tests], ci
    script = (ROOT / "scripts/test.sh").read_text()
    assert 'python -m pip install torch==2.13.0 -e ".[dev]"' in script and "apt-get install" in script
    assert script.rstrip().endswith('python -m pytest -q "$@"')
    assert (ROOT / "scripts/test.sh").stat().st_mode & 0o111, "scripts/test.sh must be executable"


def test_the_library_example_runs():
    (block,) = _code_blocks(_section(README, "Using the pieces as a library"), "python")
    assert len(block.strip().split("\n")) <= 20
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, "README.md", "exec"), {"__name__": "readme_example"})
    printed = out.getvalue().strip().split("\n")
    assert [line.split(":")[0] for line in printed] == [f"episode {e}" for e in range(1, 6)], printed


def test_every_readme_link_to_a_file_exists():
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README)
    missing = [link for link in links if not link.startswith("http") and not (ROOT / link).exists()]
    assert not missing, missing


def test_every_generated_table_and_figure_matches_its_evidence():
    stale = update(ROOT, check=True)
    assert not stale, f"run python recipes/docs_tables.py: {stale}"


@pytest.mark.cost(20)
def test_the_docs_site_builds_strictly(tmp_path):
    """A broken link, a missing anchor or a page left out of the navigation fails the build."""
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-d", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert (tmp_path / "site" / "reference" / "index.html").read_text().count("run_episode") > 0
