"""docs/ablations.md's worked ablation: its code is the package's (each example file verbatim, so the page shows
what ships), and its tables and figure are what the committed evidence generates (``recipes/docs_tables.py``)."""

import re
from pathlib import Path

import pytest

from blrhac_rl.report.docs_tables import BLOCK, DOCS_FIGURES, _loaded, digest, png_digest, render_table

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "ablations.md"
FILE_BLOCK = re.compile(r"<!-- file: (?P<path>\S+) -->\n```python\n(?P<code>.*?)```", re.S)


def test_the_pages_code_is_the_packages():
    found = {m.group("path"): m.group("code") for m in FILE_BLOCK.finditer(PAGE.read_text())}
    assert sorted(found) == ["blrhac_rl/objectives/bc_smooth.py", "blrhac_rl/objectives/normalised.py"]
    for path, code in found.items():
        assert code == (ROOT / path).read_text(), path
        assert len(code.splitlines()) <= 30, path  # a new user's loss or rule: 30 lines at most, its entry included


@pytest.mark.parametrize("name", ["ablation_losses", "ablation_rules"])
def test_the_pages_tables_are_what_their_evidence_generates(name):
    blocks = {m.group("name"): m.group("body") for m in BLOCK.finditer(PAGE.read_text())}
    assert blocks[name] == render_table(ROOT, name)


def test_the_figure_is_what_its_evidence_draws():
    figure = DOCS_FIGURES["ablation_rules"]
    assert png_digest(ROOT / figure.path) == digest(figure.data(_loaded(ROOT, figure.evidence, {})))
