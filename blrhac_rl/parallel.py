"""Independent jobs as processes, one intra-op thread each: how the studies use the cores.

The studies' jobs (the pretrainings of Table 1, the protocol runs of the adaptation study) are small models that
gain little from several intra-op threads, and lose 17x when the cores are busy with other work (the threads
wait for each other at every op). So each job runs with a fixed number of threads (:func:`threads_for`: 1 for
the quick models) and the cores are used by running jobs side by side in worker processes (:func:`run_jobs`).
Every job draws its randomness from its own named seed streams and its thread count does not depend on the
number of workers, so ``workers`` never changes a result: ``workers=1`` runs the same jobs in this process, in
order, with the same numbers.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import select
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Callable, Iterator, Sequence, TypeVar

import torch

from .locks import pid_running
from .progress import progress_bar

T = TypeVar("T")
R = TypeVar("R")

#: Models at least this wide get the cores' share of threads; narrower ones one thread (nothing to gain).
WIDE_MODEL = 128


def cpu_cores() -> int:
    """The cores this process may run on (its affinity mask: a container's or ``taskset``'s share)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def resolve_workers(workers: int, jobs: int | None = None) -> int:
    """``workers`` (0 = one per core), at most one per job."""
    n = workers or cpu_cores()
    return max(1, min(n, jobs)) if jobs is not None else max(1, n)


def threads_for(threads: int, d_model: int, workers: int = 1) -> int:
    """Intra-op threads of one job: ``threads`` when set (> 0); else 1 for a model narrower than
    :data:`WIDE_MODEL`, and the cores' share per worker for a wider one."""
    if threads > 0:
        return threads
    if d_model < WIDE_MODEL:
        return 1
    return max(1, cpu_cores() // max(1, workers))


@contextlib.contextmanager
def intra_op_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` intra-op threads, then restore the previous count."""
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


#: how often a worker checks that the process that started the pool is still there, without pidfds (seconds)
PARENT_CHECK_S = 0.25


#: What the fork server imports once, so that a worker forked from it starts in ms instead of importing them
#: (~4 s of a core each): the recipe's own module (``__main__``) and the studies' jobs.
PRELOAD = ["__main__", "blrhac_rl.studies"]


def _start_worker(threads: int, creator: int) -> None:
    torch.set_num_threads(threads)
    torch.set_num_interop_threads(1)
    threading.Thread(target=_exit_with, args=(creator,), daemon=True, name="exit-with-creator").start()


def _exit_with(creator: int) -> None:
    """End this worker when the process that started the pool is gone (killed, say): a worker left running would
    finish its job, minutes of both cores, for nobody. Its parent is the fork server, which outlives the creator
    while any worker lives, so the worker watches the creator itself: a pidfd, readable once it has exited
    (zombie or reaped), where Linux has them; else its pid, polled."""
    try:
        handle = os.pidfd_open(creator)
    except (AttributeError, OSError):
        handle = None
    if handle is not None:
        select.select([handle], [], [])
    else:
        while pid_running(creator):
            time.sleep(PARENT_CHECK_S)
    os._exit(1)


class JobPool:
    """Submit jobs, get futures: ``workers`` processes of ``threads`` intra-op threads each, or, with
    one worker, each job run here at once (its future already done), in submission order.

    Workers are forked from a fork server (:data:`PRELOAD` imported once, no torch thread pool started), not
    from this process (a forked torch may deadlock in its thread pools), so a job is a module-level function
    with picklable arguments and result. Leaving the ``with`` block waits for every job;
    an exception there cancels the jobs not yet started. ``on_done()`` is called as each job finishes (a
    progress bar's update)."""

    def __init__(
        self, workers: int = 0, threads: int = 1, jobs: int | None = None, on_done: Callable[[], object] | None = None
    ):
        self.workers, self.threads, self.on_done = resolve_workers(workers, jobs), threads, on_done
        self._executor: ProcessPoolExecutor | None = None
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> "JobPool":
        if self.workers > 1:
            context = multiprocessing.get_context("forkserver")
            context.set_forkserver_preload(PRELOAD)
            self._executor = ProcessPoolExecutor(
                self.workers, mp_context=context, initializer=_start_worker, initargs=(self.threads, os.getpid())
            )
        else:
            self._stack.enter_context(intra_op_threads(self.threads))
        return self

    def submit(self, fn: Callable[..., R], *args) -> Future:
        if self._executor is not None:
            future = self._executor.submit(fn, *args)
        else:
            future = Future()
            future.set_result(fn(*args))
        if self.on_done is not None:
            future.add_done_callback(lambda _: self.on_done())
        return future

    def __exit__(self, kind, error, traceback) -> None:
        self._stack.close()
        if self._executor is not None:
            self._executor.shutdown(wait=error is None, cancel_futures=error is not None)


def run_jobs(
    fn: Callable[[T], R],
    jobs: Sequence[T],
    workers: int = 0,
    threads: int = 1,
    progress: bool = True,
    desc: str | None = None,
) -> list[R]:
    """``[fn(job) for job in jobs]`` in a :class:`JobPool` (the same results whatever ``workers``)."""
    jobs = list(jobs)
    with progress_bar(progress, total=len(jobs), desc=desc, unit="job") as bar:
        with JobPool(workers, threads, len(jobs), on_done=lambda: bar.update(1)) as pool:
            futures = [pool.submit(fn, job) for job in jobs]
            return [future.result() for future in futures]
