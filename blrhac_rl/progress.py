"""Progress bars for long work: live on a terminal, a line every few seconds in a log file or CI."""

from __future__ import annotations

import sys

from tqdm.auto import tqdm


def progress_bar(enabled: bool = True, **kwargs) -> tqdm:
    interactive = sys.stderr.isatty()
    return tqdm(disable=not enabled, mininterval=0.1 if interactive else 10.0, **kwargs)
