#!/usr/bin/env bash
# The README's test command: install everything the tests need, then run them (extra arguments go to pytest).
# Python packages: torch's CPU wheel and the dev extra. Debian packages: chromium (the browser tests drive it;
# they fail, never skip, without it) and g++ (torch.compile's test: inductor compiles C++ on CPU), apt-got where
# this user can (root, or sudo); elsewhere the script stops, before any work, with one line saying what to do.
set -euo pipefail
cd "$(dirname "$0")/.."
python -c 'import sys; sys.exit(sys.version_info < (3, 10))' || { echo "error: python: the tests need Python >= 3.10" >&2; exit 2; }
chromium="${BLRHAC_CHROMIUM:-/usr/bin/chromium}"
if [ "$chromium" != /usr/bin/chromium ] && [ ! -x "$chromium" ]; then
    echo "error: BLRHAC_CHROMIUM: $chromium is not an executable Chromium" >&2; exit 2
fi
need=""
[ -x "$chromium" ] || need="$need chromium"
command -v g++ >/dev/null || need="$need g++"
if [ -n "$need" ]; then
    if [ "$(id -u)" = 0 ]; then sudo=""; elif command -v sudo >/dev/null; then sudo="sudo"; else sudo="none"; fi
    if ! command -v apt-get >/dev/null || [ "$sudo" = none ]; then
        echo "error: the tests need$need: install them (Debian: sudo apt-get install$need; Chromium elsewhere: set BLRHAC_CHROMIUM=/path/to/chromium)" >&2
        exit 2
    fi
    echo "installing Debian packages:$need"
    $sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq $need
fi
python -m pip install torch==2.13.0 -e ".[dev]"
export WANDB_MODE="${WANDB_MODE:-offline}"
python -m pytest -q "$@"
