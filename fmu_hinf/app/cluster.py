"""Monte Carlo on a dask cluster: the chunks of paths spread over the workers, their statistics merged here.

The unit of work is the chunk (:class:`~fmu_hinf.analysis.montecarlo.MonteCarloPlan`): the same chunk
boundaries as in one process, each chunk's statistics computed the same way wherever it runs, and merged in
chunk order as they come back. So the result equals :func:`~fmu_hinf.analysis.montecarlo.run_monte_carlo`
with the same ``chunk`` bit for bit, whatever the number of workers and whichever worker took which chunk —
on workers with the CPU and the fmu-hinf and numba versions of this process (the compiled kernel's machine
code is the host's). The numerics know nothing of dask: this module only moves chunks.
"""

from __future__ import annotations

import os

from ..analysis.montecarlo import (MonteCarlo, MonteCarloMerge, chunk_statistics, plan_monte_carlo, prepare_kernel,
                                   run_monte_carlo)
from ..core.errors import InputError
from ..core.scenario import Scenario
from .sweep import _check_scheduler, _client, local_cluster

IN_FLIGHT = 2
"""Chunks queued per worker thread: a worker never waits for its next chunk, and the chunks that finished before
the one the merge waits for stay few."""


def run_monte_carlo_on_cluster(scenario: Scenario, paths: int, *, scheduler: str = "local", workers: int = 2,
                               progress=None, notify=None, **options) -> MonteCarlo:
    """:func:`~fmu_hinf.analysis.montecarlo.run_monte_carlo` with its chunks spread over dask workers.

    Parameters
    ----------
    scenario : Scenario
    paths : int
    scheduler : str
        ``"local"`` (a ``LocalCluster`` of ``workers`` processes on this machine, each kernel on
        cores / workers threads), the address of a running dask scheduler (``tcp://host:8786``) whose
        workers have this fmu-hinf installed, or ``"serial"`` (this process).
    workers : int
        Workers of the ``LocalCluster``; ignored otherwise.
    progress, notify : callable, optional
        As for ``run_monte_carlo``; ``progress`` hears of each chunk as it finishes.
    **options
        The other arguments of ``run_monte_carlo`` (``seed``, ``scheme``, ``antithetic``, ``chunk``,
        ``design``, ``engine``, ``second_moments``).

    Returns
    -------
    MonteCarlo
        The same bits as ``run_monte_carlo(scenario, paths, **options)``.

    Examples
    --------
    >>> from fmu_hinf import load_scenario, run_monte_carlo
    >>> scenario = load_scenario("example1")
    >>> spread = run_monte_carlo_on_cluster(scenario, 3000, chunk=1000, workers=2)  # a LocalCluster of 2
    >>> here = run_monte_carlo(scenario, 3000, chunk=1000)
    >>> bool((spread.path_covariance == here.path_covariance).all() and (spread.mean == here.mean).all())
    True
    """
    _check_scheduler(scheduler)
    if scheduler == "serial":
        return run_monte_carlo(scenario, paths, progress=progress, notify=notify, **options)
    if scheduler == "local" and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InputError("workers", f"must be a whole number of at least 1, got {workers!r}")
    plan = plan_monte_carlo(scenario, paths, **options)
    cluster = None
    if scheduler == "local":
        prepare_kernel(plan, notify)  # once, into the cache the workers then load it from
        # the workers share the cores: one kernel thread per worker process and core, not a full set per worker
        threads = max(1, (os.cpu_count() or 1) // workers)
        cluster = local_cluster(workers, {"NUMBA_NUM_THREADS": str(threads)})
    try:
        with _client(cluster if cluster is not None else scheduler) as client:
            return _merged(client, plan, progress, notify)
    finally:
        if cluster is not None:
            cluster.close()


def _chunk(plan, first: int, design):
    """One chunk's statistics, and the address of the worker that computed them (it gets the next chunk)."""
    from distributed import get_worker
    return get_worker().address, chunk_statistics(plan, first, design)


def _merged(client, plan, progress, notify) -> MonteCarlo:
    """The chunks on the client's workers, each worker given a new chunk as it finishes one (dask would place the
    first chunks, whose duration it does not know yet, on one worker), merged in chunk order."""
    from distributed import as_completed
    slots = {worker: threads for worker, threads in client.nthreads().items() if threads}
    if not slots:
        raise InputError("scheduler", f"the dask scheduler at {client.scheduler.address} has no workers")
    if notify is not None:
        notify(f"{len(plan.firsts)} chunks of up to {plan.chunk:,} paths on {len(slots)} dask workers "
               f"({client.scheduler.address})")
    if progress is not None:
        progress(0)
    merge, firsts = MonteCarloMerge(plan), list(plan.firsts)
    shared = client.scatter(plan, broadcast=True)
    design = None
    if plan.shares_first_design:  # the others take the design the first chunk's controller makes, as in one process
        _, first = client.submit(_chunk, shared, firsts.pop(0), None, pure=False).result()
        merge.add(first)
        design = first.design
        if progress is not None:
            progress(plan.size(first.first))
    queue = iter(list(firsts))  # the merge pops from firsts

    def submit(worker: str, first: int):
        # another worker may take it if this one leaves the cluster
        return client.submit(_chunk, shared, first, design, workers=[worker], allow_other_workers=True, pure=False)

    rounds = [worker for _ in range(IN_FLIGHT) for worker, threads in slots.items() for _ in range(threads)]
    running = as_completed([submit(worker, first) for worker, first in zip(rounds, queue)])
    waiting = {}
    for future in running:
        worker, chunk = future.result()
        if progress is not None:
            progress(plan.size(chunk.first))
        waiting[chunk.first] = chunk
        following = next(queue, None)
        if following is not None:
            running.add(submit(worker, following))
        while firsts and firsts[0] in waiting:
            merge.add(waiting.pop(firsts.pop(0)))
    return merge.result()
