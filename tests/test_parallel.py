"""Worker processes for independent jobs: the same results, in order, whatever the number of workers."""

import os
import signal
import time

import pytest
import torch

from blrhac_rl.parallel import JobPool, intra_op_threads, resolve_workers, run_jobs, threads_for
from recipe_process import StartedRecipe


def draw(seed: int) -> tuple[int, int, list[float]]:
    """A job: the worker's pid, its intra-op threads and a seeded draw (module level, so a worker process finds it)."""
    gen = torch.Generator().manual_seed(seed)
    return os.getpid(), torch.get_num_threads(), torch.rand(3, generator=gen).tolist()


def fail(x: int) -> int:
    raise ValueError(f"job {x} failed")


def test_two_workers_give_the_results_of_one_in_order_in_other_processes():
    seeds = list(range(6))
    here = run_jobs(draw, seeds, workers=1, threads=1, progress=False)
    spawned = run_jobs(draw, seeds, workers=2, threads=1, progress=False)
    assert [r[2] for r in spawned] == [r[2] for r in here]
    assert {r[0] for r in here} == {os.getpid()}
    assert os.getpid() not in {r[0] for r in spawned} and len({r[0] for r in spawned}) <= 2
    assert {r[1] for r in spawned} == {1} and {r[1] for r in here} == {1}


def test_a_failing_job_raises_its_own_error():
    with pytest.raises(ValueError, match="job 1 failed"):
        run_jobs(fail, [1, 2], workers=2, progress=False)
    with pytest.raises(ValueError, match="job 1 failed"):
        run_jobs(fail, [1, 2], workers=1, progress=False)


def test_one_worker_runs_here_with_the_threads_asked_and_restores_them():
    before = torch.get_num_threads()
    with JobPool(workers=1, threads=1) as pool:
        assert pool.submit(draw, 0).result()[:2] == (os.getpid(), 1)
    assert torch.get_num_threads() == before
    with intra_op_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_thread_and_worker_rules():
    assert threads_for(0, d_model=32) == 1  # a quick model gains nothing from more threads
    assert threads_for(3, d_model=32) == 3  # an explicit count wins
    assert threads_for(0, d_model=256, workers=1) >= 1
    assert resolve_workers(5, jobs=2) == 2 and resolve_workers(1, jobs=8) == 1 and resolve_workers(0) >= 1


POOL_SCRIPT = """
import os, sys, time
from blrhac_rl.parallel import JobPool

def pid(_):
    time.sleep(0.2)
    return os.getpid()

def nap(seconds):
    time.sleep(seconds)

if __name__ == "__main__":
    with JobPool(workers=2, threads=1) as pool:
        pids = {future.result() for future in [pool.submit(pid, i) for i in range(4)]}
        print(" ".join(map(str, sorted(pids))), flush=True)
        pool.submit(nap, 120)
        pool.submit(nap, 120)
        time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as status:
            return "State:\\tZ" not in status.read()  # a zombie has exited (its new parent reaps it)
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
@pytest.mark.cost(7)
def test_workers_end_with_the_process_that_started_them(tmp_path):
    """A study killed mid-job leaves no worker running its job for nobody (they were seen using both cores for
    minutes after the recipe's process was gone)."""
    script = tmp_path / "pool.py"
    script.write_text(POOL_SCRIPT)
    parent = StartedRecipe(str(script), cwd=tmp_path)  # a process of its own, forked from the warm interpreter
    try:
        workers = [int(p) for p in parent.wait_for("\n").split()]
        assert workers and all(_alive(p) for p in workers)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(p) for p in workers), "a worker outlived its parent"
    finally:
        parent.send_signal(signal.SIGKILL)
