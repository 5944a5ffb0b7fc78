"""Monte Carlo spread over dask workers: the same bits as one process, whatever the split."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_same_statistics
from fmu_hinf.analysis.montecarlo import run_monte_carlo
from fmu_hinf.app.cluster import run_monte_carlo_on_cluster
from fmu_hinf.core.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("mean", "second", "path_mean", "path_covariance")


def assert_identical(run, reference):
    assert run.paths == reference.paths
    for name in FIELDS:
        assert np.array_equal(getattr(run, name), getattr(reference, name)), name


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A `dask scheduler` and two `dask worker` processes on loopback, started with the dask command line; the
    workers import this checkout of fmu-hinf. Fails (never skips) when they do not come up."""
    folder = tmp_path_factory.mktemp("dask")
    address_file = folder / "scheduler.json"
    environment = {**os.environ, "PYTHONPATH": str(ROOT)}
    dask = [sys.executable, "-m", "dask"]
    processes = [subprocess.Popen(dask + ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                          "--scheduler-file", str(address_file)], cwd=folder, env=environment,
                                  stdout=subprocess.DEVNULL, stderr=open(folder / "scheduler.log", "w"))]
    try:
        deadline = time.monotonic() + 60
        while not address_file.is_file() and time.monotonic() < deadline:
            assert processes[0].poll() is None, (folder / "scheduler.log").read_text()[-2000:]
            time.sleep(0.2)
        assert address_file.is_file(), "the dask scheduler did not start within 60 s"
        address = json.loads(address_file.read_text())["address"]
        for index in range(2):
            processes.append(subprocess.Popen(
                dask + ["worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name",
                        f"worker-{index}"],
                cwd=folder, env={**environment, "NUMBA_NUM_THREADS": "1"}, stdout=subprocess.DEVNULL,
                stderr=open(folder / f"worker-{index}.log", "w")))
        from distributed import Client
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
        yield address
    finally:
        # the workers first, while the scheduler they say goodbye to is still there
        for process in reversed(processes):
            process.terminate()
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=30)


def executed(address) -> dict:
    from distributed import Client
    with Client(address) as client:
        return client.run(lambda dask_worker: dask_worker.state.executed_count)


@pytest.mark.slow
@pytest.mark.parametrize("paths, chunk", [(3000, 1000), (2900, 250)])
def test_the_cluster_run_equals_the_one_process_run_bit_for_bit(dask_cluster, scenarios, paths, chunk):
    # two splits: 3 chunks over 2 workers, and 12 chunks (the last of 150 paths) over them
    scenario = scenarios["example2"]
    reference = run_monte_carlo(scenario, paths, chunk=chunk)
    before = executed(dask_cluster)
    run = run_monte_carlo_on_cluster(scenario, paths, chunk=chunk, scheduler=dask_cluster)
    assert_identical(run, reference)
    after = executed(dask_cluster)
    assert all(after[worker] > before[worker] for worker in after) and len(after) == 2, (before, after)


@pytest.mark.slow
def test_the_numpy_engine_on_the_cluster_gives_the_first_chunks_design_to_the_others_as_in_one_process(
        dask_cluster, scenarios):
    from fmu_hinf.core.signals import parse_signal
    scenario = scenarios["example1"]
    worst = scenario.replace(disturbances={name: parse_signal(name, "worst-case", signal.size)
                                           for name, signal in scenario.disturbances.items()})
    reference = run_monte_carlo(worst, 60, chunk=15)  # the worst case runs on the numpy engine
    assert_identical(run_monte_carlo_on_cluster(worst, 60, chunk=15, scheduler=dask_cluster), reference)


@pytest.mark.slow
def test_montecarlo_on_a_local_cluster_prints_what_one_process_prints(tmp_path):
    command = [sys.executable, "-m", "fmu_hinf", "montecarlo", "example1", "--paths", "5000", "--chunk", "700",
               "--json"]
    outputs = [subprocess.run(command + extra, capture_output=True, text=True, timeout=600, cwd=ROOT)
               for extra in ([], ["--scheduler", "local", "--workers", "2"])]
    for done in outputs:
        assert done.returncode == 0 and done.stderr == "", done.stderr[-2000:]
    assert outputs[0].stdout == outputs[1].stdout


@pytest.mark.slow
def test_a_chunks_sums_do_not_depend_on_the_kernels_thread_count():
    # numba's threads take the kernel's ranges of paths in any order; each range keeps its own sums
    script = ("import hashlib, fmu_hinf; mc = fmu_hinf.run_monte_carlo(fmu_hinf.load_scenario('example2'), 3000, "
              "chunk=1500); print(hashlib.sha256(b''.join(getattr(mc, name).tobytes() for name in "
              f"{FIELDS!r})).hexdigest())")
    digests = set()
    for threads in ("1", "2"):
        done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600, cwd=ROOT,
                              env={**os.environ, "NUMBA_NUM_THREADS": threads})
        assert done.returncode == 0, done.stderr[-2000:]
        digests.add(done.stdout.strip())
    assert len(digests) == 1


@pytest.mark.slow
def test_an_adapting_controller_runs_in_several_chunks_and_each_path_is_the_same(scenarios):
    # every chunk after the first used to be given the first's gains, which an adapting controller refuses
    from fmu_hinf import load_scenario
    scenario = load_scenario("example4").replace(adapt=True)
    chunked, whole = run_monte_carlo(scenario, 6, chunk=3), run_monte_carlo(scenario, 6, chunk=6)
    assert_same_statistics(chunked, whole)
    assert chunked.adaptation == whole.adaptation


def test_workers_without_a_local_cluster_and_a_bad_scheduler_are_named(scenarios):
    from fmu_hinf.app.cli import main
    assert main(["montecarlo", "example1", "--paths", "10", "--workers", "2"]) == 2
    with pytest.raises(InputError, match="address of a dask scheduler") as error:
        run_monte_carlo_on_cluster(scenarios["example1"], 10, scheduler="localhost")
    assert error.value.field == "scheduler"
    with pytest.raises(InputError, match="at least 1") as error:
        run_monte_carlo_on_cluster(scenarios["example1"], 10, scheduler="local", workers=0)
    assert error.value.field == "workers"
