"""Fill docs/housekeep.md's generated tables from the committed evidence, docs/evidence/housekeep-seed<k>/.

    python scripts/housekeep_docs.py            # rewrite the page's blocks
    python scripts/housekeep_docs.py --check    # write nothing; exit 1 when a block differs from its evidence
    python scripts/housekeep_docs.py --add-evidence OUT_DIR/seed0 --seed 0 --command "..." --commit HEX --load "..."

Each block sits between ``<!-- docs-table: housekeep-<name> -->`` and ``<!-- /docs-table: housekeep-<name> -->``
(the markers of recipes/docs_tables.py, issue 40) and is what the report's section "Real preferences against the
paper's population" renders (``blrhac_rl.report.housekeep.section_blocks``) from the evidence's CSVs, one folder
per seed, and the shipped annotations.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import sys
from datetime import datetime
from pathlib import Path

from blrhac_rl.jsonio import write_json
from blrhac_rl.report.fidelity import rows_of
from blrhac_rl.report.housekeep import section_blocks
from blrhac_rl.report.report import (
    ADAPT_KEY, RESULT_FILES, ZERO_SHOT_KEY, load_results, start_claim, switch_claim, tracking_claim,
)
from blrhac_rl.report.seeds import INTERVALS, over_seeds

ROOT = Path(__file__).resolve().parents[1]
PAGE = Path("docs") / "housekeep.md"
EVIDENCE = Path("docs") / "evidence"
SWITCH_AFTER = 10


def blocks(root: Path) -> dict[str, str]:
    """Every block of the page, by marker name, from ``root``'s evidence."""
    folders = sorted((root / EVIDENCE).glob("housekeep-seed*"), key=lambda p: int(p.name.removeprefix("housekeep-seed")))
    if not folders:
        raise SystemExit(f"error: {root / EVIDENCE}/housekeep-seed<k>/: no evidence")
    per_seed = {int(f.name.removeprefix("housekeep-seed")): load_results(f) for f in folders}
    zero_shot = rows_of(over_seeds({s: t["zero_shot"] for s, t in per_seed.items()}, ZERO_SHOT_KEY,
                                   {m: INTERVALS[m] for m in INTERVALS} | {"regret": None}))
    adaptation = rows_of(over_seeds({s: t["adaptation"] for s, t in per_seed.items()}, ADAPT_KEY, dict(INTERVALS)))
    made = section_blocks(per_seed, zero_shot, adaptation, SWITCH_AFTER, start_claim, tracking_claim, switch_claim, rows_of)
    line = f"*From docs/evidence/{', '.join(f.name for f in folders)} (seeds {', '.join(map(str, per_seed))}).*"
    return {f"housekeep-{name}": f"{text}\n\n{line}" if "|" in text else text for name, text in made.items()}


def add_evidence(root: Path, seed_dir: Path, seed: int, command: str, commit: str, load: str, notes: str) -> Path:
    """Copy one seed's result files (the report's inputs, and timing.json) verbatim into a new
    ``docs/evidence/housekeep-seed<seed>/`` with the source.json of docs/evidence/ (command, commit, date, load,
    notes, each file's sha256); an existing folder is never overwritten."""
    folder = root / EVIDENCE / f"housekeep-seed{seed}"
    if folder.exists():
        raise SystemExit(f"error: {folder}: exists; evidence is never overwritten")
    if not re.fullmatch(r"[0-9a-f]{40}", commit):
        raise SystemExit(f"error: --commit: expected 40 hex digits, got {commit!r}")
    files = [seed_dir / f for f in (*RESULT_FILES.values(), "timing.json") if (seed_dir / f).is_file()]
    tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}")
    tmp.mkdir(parents=True)
    for path in files:
        shutil.copyfile(path, tmp / path.name)
    date = datetime.fromtimestamp(max(p.stat().st_mtime for p in files)).astimezone().isoformat(timespec="seconds")
    source = {"command": command, "commit": commit, "date": date, "load": load, "notes": notes,
              "files": {p.name: hashlib.sha256((tmp / p.name).read_bytes()).hexdigest() for p in files}}
    write_json(tmp / "source.json", source, indent=2)
    os.replace(tmp, folder)
    return folder


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=ROOT)
    parser.add_argument("--check", action="store_true")
    parser.add_argument("--add-evidence", type=Path, metavar="SEED_DIR", help="copy a seed's files into docs/evidence/")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--command", default="")
    parser.add_argument("--commit", default="")
    parser.add_argument("--load", default="")
    parser.add_argument("--notes", default="")
    args = parser.parse_args(argv)
    if args.add_evidence:
        if args.seed is None or not args.command or not (args.load or args.notes):
            parser.error("--add-evidence needs --seed, --command and --load or --notes")
        print(f"wrote {add_evidence(args.root, args.add_evidence, args.seed, args.command, args.commit, args.load, args.notes)}")
        return 0
    page = args.root / PAGE
    text = page.read_text()
    made = blocks(args.root)
    stale = []

    def fill(match: re.Match) -> str:
        name = match.group("name")
        if name not in made:
            return match.group(0)
        body = made[name] + "\n"
        if match.group("body") != body:
            stale.append(name)
        return f"{match.group(1)}{body}{match.group(4)}"

    new = re.sub(r"(<!-- docs-table: (?P<name>housekeep-[\w-]+) -->\n)(?P<body>.*?)(<!-- /docs-table: (?P=name) -->)",
                 fill, text, flags=re.S)
    missing = sorted(set(made) - set(re.findall(r"<!-- docs-table: (housekeep-[\w-]+) -->", text)))
    if missing:
        print(f"error: {page}: no block for {missing}", file=sys.stderr)
        return 1
    if args.check:
        if stale:
            print(f"error: {page}: stale blocks {stale}: run python scripts/housekeep_docs.py", file=sys.stderr)
            return 1
        return 0
    if new != text:
        page.write_text(new)
    print(f"{page}: rewrote {stale or 'nothing'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
