"""Worker processes for independent jobs: the same results, in order, whatever the number of workers."""

import os

import pytest
import torch

from blrhac_rl.parallel import JobPool, intra_op_threads, resolve_workers, run_jobs, threads_for


def draw(seed: int) -> tuple[int, int, list[float]]:
    """A job: the worker's pid, its intra-op threads and a seeded draw (module level, so a spawned worker finds it)."""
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
