"""docs/housekeep.md's generated tables are what its committed evidence gives, and the evidence is the runs' own
files (sha256 in source.json, the convention of docs/evidence/)."""

import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EVIDENCE = sorted((ROOT / "docs" / "evidence").glob("housekeep-seed*"))


def test_the_evidence_is_the_runs_files():
    assert len(EVIDENCE) >= 3, "3 seeds of evidence"
    for folder in EVIDENCE:
        source = json.loads((folder / "source.json").read_text())
        assert re.fullmatch(r"[0-9a-f]{40}", source["commit"]) and source["command"] and source["date"]
        assert source.get("load") or source.get("notes")
        for name, digest in source["files"].items():
            assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest, folder / name
        assert {"zero_shot.csv", "adaptation.csv", "adaptation_switch.csv", "compute.csv"} <= set(source["files"])


def test_the_page_matches_its_evidence():
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "housekeep_docs.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
