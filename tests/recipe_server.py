"""A warm interpreter that runs recipe scripts as ``__main__`` in forked children (see :mod:`recipe_process`).

Protocol: one JSON request per line on stdin, one JSON answer per line on stdout:

* ``{script, args, cwd, env, stdout, stderr, timeout}`` runs the script to its end: ``{returncode, timed_out}``;
* the same with ``"start": true`` forks it and answers ``{pid}`` at once (a server that runs while the tests talk
  to it); ``{"wait": pid, "timeout": t}`` then answers ``{returncode}`` once it has exited, or ``null`` after
  ``t`` seconds (this process is its parent, so only it can reap it).
 The imports every recipe pays (torch, tensordict,
torchrl, hydra, matplotlib and the package) are paid once here, before the first fork; what they printed
on stderr is written at the start of every child's stderr, as a fresh interpreter would print it.
"""

import atexit
import importlib
import json
import os
import runpy
import signal
import sys
import tempfile
import threading
import time
import traceback
import weakref

#: wandb (and what its first ``wandb.init`` imports) makes temporary folders at import, its media and artifact
#: staging folders; each child gets folders of its own (:func:`rehome`), so that one child's exit handlers cannot
#: remove them under the next.
PRELOAD = (
    "torch", "tensordict", "torchrl", "hydra", "omegaconf", "matplotlib.pyplot", "blrhac_rl",
    "blrhac_rl.config", "blrhac_rl.studies.reproduce", "blrhac_rl.studies.table1",
    "blrhac_rl.studies.adaptation_study", "blrhac_rl.studies.sweep", "blrhac_rl.training",
    "blrhac_rl.benchmarks", "blrhac_rl.assistant.app", "wandb", "wandb.sdk.launch.inputs.internal",
)


def preload() -> tuple[bytes, list[tempfile.TemporaryDirectory]]:
    """Import :data:`PRELOAD` with fd 2 sent to a file; returns what was written there and the temporary folders
    the imports made."""
    made = []
    make = tempfile.TemporaryDirectory.__init__

    def recorded(self, *args, **kwargs):
        make(self, *args, **kwargs)
        made.append(self)

    tempfile.TemporaryDirectory.__init__ = recorded
    with tempfile.TemporaryFile() as err:
        saved = os.dup(2)
        os.dup2(err.fileno(), 2)
        try:
            for name in PRELOAD:
                importlib.import_module(name)
            sys.stderr.flush()
        finally:
            tempfile.TemporaryDirectory.__init__ = make
            os.dup2(saved, 2)
            os.close(saved)
        err.seek(0)
        return err.read(), made


def rehome(folders: list[tempfile.TemporaryDirectory], under: str) -> None:
    """In a child: each import-time temporary folder becomes a fresh one of the child's in ``under`` (the run's
    own temporary folder, which the test removes, so a killed child leaves nothing), removed at its exit as the
    import would have arranged; the server's folders are left to the server."""
    for folder in folders:
        folder._finalizer.detach()
        folder.name = tempfile.mkdtemp(suffix=os.path.basename(folder.name)[-20:], dir=under)
        folder._finalizer = weakref.finalize(
            folder, folder._cleanup, folder.name, warn_message=f"Implicitly cleaning up {folder!r}",
            ignore_errors=folder._ignore_cleanup_errors,
        )


def child(request: dict, banner: bytes, folders: list[tempfile.TemporaryDirectory]) -> None:
    """In the forked child: become ``python script args...`` in ``cwd`` with ``env``, run, exit with its code."""
    code = 1
    try:
        os.setpgid(0, 0)
        rehome(folders, os.path.dirname(request["stdout"]))
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        for fd, key in ((1, "stdout"), (2, "stderr")):
            if fd == 2 and request["stderr"] == request["stdout"]:  # stderr=STDOUT: one file, one offset
                os.dup2(1, 2)
                continue
            out = os.open(request[key], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.dup2(out, fd)
            os.close(out)
        os.write(2, banner)
        script = request["script"]
        sys.argv = [script, *request["args"]]
        sys.path[0] = os.path.dirname(os.path.abspath(script))
        try:
            runpy.run_path(script, run_name="__main__")
            code = 0
        except SystemExit as exit_:
            if exit_.code is None:
                code = 0
            elif isinstance(exit_.code, int):
                code = exit_.code
            else:
                print(exit_.code, file=sys.stderr)
                code = 1
        except BaseException:
            traceback.print_exc()
            code = 1
        threading._shutdown()  # what interpreter shutdown does first: join the non-daemon threads
        atexit._run_exitfuncs()
    except BaseException:
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(code)


def wait(pid: int, timeout: float | None) -> tuple[int, bool]:
    """The child's return code as :mod:`subprocess` gives it (``-signal`` when killed); its group is killed
    after ``timeout`` seconds."""
    deadline = None if timeout is None else time.monotonic() + timeout
    timed_out = False
    while True:
        done, status = os.waitpid(pid, os.WNOHANG if deadline is not None else 0)
        if done:
            return os.waitstatus_to_exitcode(status), timed_out
        if deadline is not None and time.monotonic() > deadline:
            timed_out = True
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            deadline = None
        else:
            time.sleep(0.01)


def exited(pid: int, timeout: float) -> int | None:
    """A started child's return code once it has exited, or None if it still runs after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.01)


def main() -> None:
    banner, folders = preload()
    if threading.active_count() != 1:
        raise SystemExit(f"recipe_server: the imports started threads {threading.enumerate()}; forking is unsafe")
    for line in sys.stdin:
        request = json.loads(line)
        if "wait" in request:
            answer = {"returncode": exited(request["wait"], request["timeout"])}
        else:
            sys.stdout.flush()
            pid = os.fork()
            if pid == 0:
                child(request, banner, folders)
            if request.get("start"):
                answer = {"pid": pid}
            else:
                returncode, timed_out = wait(pid, request.get("timeout"))
                answer = {"returncode": returncode, "timed_out": timed_out}
        sys.stdout.write(json.dumps(answer) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
