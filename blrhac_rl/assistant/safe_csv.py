"""CSV files safe to open in a spreadsheet (OWASP's CSV injection advice): a text cell a spreadsheet would
read as a formula (starting with ``=``, ``+``, ``-``, ``@``, a TAB or a CR, or with one of them after leading
spaces, or the full-width ``＝ ＋ － ＠``) gets a ``'`` in front, so it is shown as the text it is. Numbers are
written as numbers; every text cell is treated alike, participant ids and condition names too, so a database
recorded before ids were checked (``-1-1``) comes out inert as well."""

from __future__ import annotations

import csv
import io
from typing import Any, Iterable

#: what makes a spreadsheet read a cell as a formula (or a DDE command) when it starts with it
TRIGGERS = ("=", "+", "-", "@", "\t", "\r", "\uff1d", "\uff0b", "\uff0d", "\uff20")


def inert(cell: Any) -> Any:
    """``cell`` as written to a CSV: a text starting with a formula trigger gets a leading ``'``."""
    if isinstance(cell, str) and cell.lstrip(" ").startswith(TRIGGERS):
        return "'" + cell
    return cell


def csv_text(rows: Iterable[Iterable[Any]]) -> str:
    """The rows as CSV text (every field that needs it quoted), each text cell made :func:`inert`."""
    out = io.StringIO()
    writer = csv.writer(out)
    for row in rows:
        writer.writerow([inert(cell) for cell in row])
    return out.getvalue()
