"""The docs' result tables and figures from the evidence committed in docs/evidence/ (blrhac_rl.report.docs_tables).

    python recipes/docs_tables.py              # rewrite every generated table (README.md, docs/*.md) and figure
    python recipes/docs_tables.py --check      # write nothing; exit 1 naming each table or figure that is stale
    python recipes/docs_tables.py --add-evidence table1-seed3 --run-dir results/zs-seed3 --files zero_shot.csv \\
        --command "python recipes/zero_shot.py env=all seed=3" --load "1.2 (2 cores)"

A development tool, not an experiment, so plain flags rather than a hydra config; errors are one line.
"""

import argparse
import subprocess
import sys
from pathlib import Path

from blrhac_rl.errors import ConfigError
from blrhac_rl.report.docs_tables import add_evidence, update

ROOT = Path(__file__).resolve().parents[1]


def head_commit(root: Path) -> str:
    return subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=ROOT, help="the repository (README.md, docs/, docs/evidence/)")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a page or figure is stale")
    parser.add_argument("--add-evidence", metavar="NAME", help="copy a run's files into docs/evidence/NAME/")
    parser.add_argument("--run-dir", type=Path, help="the run's out_dir (with --add-evidence)")
    parser.add_argument("--files", nargs="+", default=[], help="the run's files to copy verbatim")
    parser.add_argument("--command", default="", help="the command that made them")
    parser.add_argument("--commit", help="the commit it ran at (default: HEAD)")
    parser.add_argument("--date", help="when it ran (default: the newest file's time)")
    parser.add_argument("--load", default="", help="the machine's load at the start")
    parser.add_argument("--notes", default="", help="anything else a reader needs (what ran beside it)")
    parser.add_argument("--wall-s", type=float, help="its wall time in seconds")
    args = parser.parse_args(argv)
    try:
        if args.add_evidence:
            if args.run_dir is None or not args.files:
                raise ConfigError("--add-evidence: needs --run-dir and --files")
            folder = add_evidence(
                args.root, args.add_evidence, args.run_dir, args.files, args.command,
                args.commit or head_commit(args.root), args.load, args.notes, args.date, args.wall_s,
            )
            print(f"wrote {folder}")
            return 0
        stale = update(args.root, check=args.check)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for item in stale:
        print(f"{'stale' if args.check else 'rewrote'}: {item.where}: {item.what}")
    if args.check and stale:
        print("the pages disagree with their evidence: run python recipes/docs_tables.py", file=sys.stderr)
        return 1
    if not stale:
        print("every generated table and figure matches its evidence")
    return 0


if __name__ == "__main__":
    sys.exit(main())
