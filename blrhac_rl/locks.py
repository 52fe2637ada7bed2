"""One run per out_dir: a lock file held for the whole run, and the clean-up of what killed runs left behind.

The lock of ``<parent>/<name>`` is the sibling file ``<parent>/.<name>.lock``, created with ``O_EXCL`` and
naming the holder's PID, host and start time; a sibling (not a file inside) so that it never makes an out_dir
non-empty and survives the atomic rename a dataset is finished with. A second run is refused with the holder's
name. A lock is *stale* when its host is this host and its PID no longer runs; it is then taken over, with a
message. A lock of another host is never taken over (its PID cannot be checked from here): the message names
the file to remove once that run is known to be gone. Locks are re-entrant within one process, so a recipe
can hold its out_dir while the library functions it calls lock the same directory again. A caller that
only needs what the holder is making (a dataset: the jobs of a sweep share one) may wait for the lock instead,
for a bounded time.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import sys
import time
from pathlib import Path
from typing import Iterator

from .errors import OutDirError

_HELD: dict[Path, int] = {}


def lock_path(out_dir: str | Path) -> Path:
    out_dir = Path(out_dir).absolute()
    return out_dir.parent / f".{out_dir.name}.lock"


def check_out_dir(out_dir: str | Path, field: str = "out_dir") -> Path:
    """``out_dir`` if it is a directory or can become one: no existing part of the path is a file."""
    path = Path(out_dir)
    if not str(out_dir) or path.name in ("", ".", ".."):
        raise OutDirError(f"{field}: expected a directory path with a name, got {str(out_dir)!r}")
    for part in (path, *path.absolute().parents):
        if part.exists():
            if not part.is_dir():
                what = "is" if part == path else f"lies under {part}, which is"
                raise OutDirError(f"{field}: expected a directory (or a path that does not exist yet), but {path} {what} a file")
            break
    return path


def pid_running(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (one we may not signal counts as running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _holder(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    ok = isinstance(data, dict) and isinstance(data.get("pid"), int) and isinstance(data.get("host"), str)
    return data if ok else None


def _describe(holder: dict) -> str:
    return f"PID {holder['pid']} on host {holder['host']!r} (since {holder.get('started', '?')})"


#: Seconds between two looks at a lock being waited for.
POLL_S = 1.0


def _acquire(out_dir: Path, field: str, wait: float = 0.0) -> Path:
    path = lock_path(out_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
          "argv": sys.argv}
    deadline, takeovers, waited = time.monotonic() + wait, 0, False
    while takeovers < 3:
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            holder = _holder(path)
            if holder is not None and holder["host"] == me["host"] and not pid_running(holder["pid"]):
                _take_over(path, holder, out_dir)
                takeovers += 1
                continue
            if time.monotonic() < deadline:
                if not waited:
                    who = _describe(holder) if holder is not None else f"the writer of {path}"
                    print(f"waiting up to {wait:.0f} s for {out_dir}: in use by {who}", file=sys.stderr)
                    waited = True
                time.sleep(POLL_S)
                continue
            after = f" (waited {wait:.0f} s)" if wait else ""
            if holder is None:
                raise OutDirError(
                    f"{field}: {out_dir} is locked by {path}, which names no holder (being written, or left by a "
                    f"crash){after}; remove that file once no run uses the {field}"
                ) from None
            raise OutDirError(
                f"{field}: {out_dir} is in use by another run, {_describe(holder)}{after}; wait for it to finish or "
                f"choose another {field} (if that run is gone, remove {path})"
            ) from None
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        return path
    raise OutDirError(f"{field}: could not take the lock {path} of {out_dir}; another run keeps taking it")


def _take_over(path: Path, holder: dict, out_dir: Path) -> None:
    """Remove a stale lock; renaming it first means only one of two runs taking it over removes it."""
    grabbed = path.with_name(f"{path.name}.stale-{os.getpid()}-{time.monotonic_ns()}")
    try:
        os.rename(path, grabbed)
    except FileNotFoundError:
        return  # another run took it over first; try again
    now = _holder(grabbed)
    if now != holder:  # a fresh lock replaced the stale one meanwhile: put it back
        with contextlib.suppress(OSError):
            os.link(grabbed, path)
        grabbed.unlink(missing_ok=True)
        return
    grabbed.unlink(missing_ok=True)
    print(f"taking over the stale lock of {out_dir}: {_describe(holder)} is no longer running", file=sys.stderr)


def _release(path: Path) -> None:
    holder = _holder(path)
    if holder is not None and holder["pid"] == os.getpid() and holder["host"] == socket.gethostname():
        path.unlink(missing_ok=True)


def hold_out_dir(out_dir: str | Path, field: str = "out_dir", wait: float = 0.0):
    """Hold the lock of ``out_dir`` for the ``with`` block; refuse with a message naming the current holder, or,
    with ``wait`` seconds, first wait (saying for whom) until the holder lets go."""
    return hold_path(check_out_dir(out_dir, field), field, wait)


@contextlib.contextmanager
def hold_path(out_dir: str | Path, field: str = "out_dir", wait: float = 0.0) -> Iterator[Path]:
    """:func:`hold_out_dir` for any path, a file too (a server's database: one server per database)."""
    out_dir = Path(out_dir).absolute()
    if _HELD.get(out_dir):
        _HELD[out_dir] += 1
        try:
            yield out_dir
        finally:
            _HELD[out_dir] -= 1
        return
    path = _acquire(out_dir, field, wait)
    _HELD[out_dir] = 1
    try:
        yield out_dir
    finally:
        del _HELD[out_dir]
        _release(path)


def clean_stale_temps(out_dir: str | Path) -> list[Path]:
    """Remove the ``.<name>.tmp-<pid>-*`` siblings of ``out_dir`` left by runs that no longer exist.

    Call it while holding ``out_dir``'s lock: then no live run of this host writes them, and the PID check
    keeps the temp folders of a live process (an old version without locks) untouched.
    """
    out_dir = Path(out_dir).absolute()
    removed = []
    if not out_dir.parent.is_dir():
        return removed
    for tmp in out_dir.parent.glob(f".{out_dir.name}.tmp-*"):
        pid = tmp.name.removeprefix(f".{out_dir.name}.tmp-").split("-")[0]
        if not pid.isdigit() or int(pid) == os.getpid() or pid_running(int(pid)):
            continue
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        print(f"removed {tmp}: a temporary folder left by PID {pid}, which is no longer running", file=sys.stderr)
        removed.append(tmp)
    return removed
