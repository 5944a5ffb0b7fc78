"""Paired forks: the hybrid controller and its alternatives on the same noise, against the exact moments."""

import numpy as np
import pytest

from conftest import EXAMPLES
from fmu_hinf.analysis.forks import COMPARISONS, fork_laws, fork_summary, run_fork
from fmu_hinf.analysis.moments import _exact_moments_by_ode, exact_moments
from fmu_hinf.analysis.montecarlo import run_monte_carlo
from fmu_hinf.app.scenario_files import load_scenario
from fmu_hinf.core.errors import InputError

FORKS = COMPARISONS[:2]
"""The fork at T1 on stage 3's window and the fork at tN on stage 2's: what each stage buys where it acts.
(Pairing need not narrow every interval: on example5 after T1 the hybrid's and the open loop's errors are
slightly anti-correlated, and the paired interval is the wider one.)"""


@pytest.fixture(scope="module")
def forks(scenarios, designs):
    return {name: run_fork(scenarios[name], 3000, design=designs[name]) for name in EXAMPLES}


@pytest.mark.parametrize("name", EXAMPLES)
def test_the_paired_interval_is_narrower_than_the_unpaired_one(forks, name):
    for comparison in FORKS:
        row = forks[name].compare(comparison)
        assert 0 < row["difference_se"] < row["difference_se_unpaired"], (comparison, row)
    # on Example 1 pairing makes the interval of the fork at T1 more than ten times narrower
    if name == "example1":
        row = forks[name].compare(FORKS[0])
        assert row["difference_se"] * 10 < row["difference_se_unpaired"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["example4", "example5"])
def test_the_paired_interval_is_narrower_on_the_references_that_change(name):
    # the numpy engine runs them (band-limited noise on the reference, which changes after tN)
    fork = run_fork(load_scenario(name), 60, chunk=30)
    assert fork.executor == "numpy"
    for comparison in FORKS:
        row = fork.compare(comparison)
        assert 0 < row["difference_se"] < row["difference_se_unpaired"], (comparison, row)


@pytest.mark.parametrize("name", EXAMPLES)
def test_monte_carlo_and_exact_moment_forks_agree_within_three_standard_errors(scenarios, forks, name):
    summary = fork_summary(scenarios[name], forks[name])
    for row in summary["comparisons"]:
        assert row["z_scheme"] is not None and abs(row["z_scheme"]) < 3, row
    for alternative, entry in summary["alternatives"].items():
        for window in range(3):
            gap = entry["rms_e"][window] - entry["rms_e_scheme"][window]
            assert abs(gap) < 3 * entry["rms_e_se"][window] + 1e-12, (alternative, window)


def test_the_hybrid_of_the_fork_is_the_monte_carlo_run_on_the_same_paths(scenarios, designs, forks):
    mc = run_monte_carlo(scenarios["example1"], 3000, design=designs["example1"], second_moments=False)
    rms, se = mc.stage_rms_e()
    fork = forks["example1"]
    for window in (1, 2, 3):
        assert fork.rms("hybrid", window) == pytest.approx((rms[window - 1], se[window - 1]), rel=1e-10)


def test_the_kernel_and_the_numpy_engine_run_the_same_fork(scenarios, designs):
    # the alternatives are the same paths in both executors: every measurement agrees to rounding
    kernel = run_fork(scenarios["example2"], 40, design=designs["example2"], engine="numba")
    engine = run_fork(scenarios["example2"], 40, design=designs["example2"], engine="numpy", chunk=25)
    assert (kernel.executor, engine.executor) == ("numba", "numpy")
    np.testing.assert_allclose(kernel.mean, engine.mean, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(kernel.covariance, engine.covariance, rtol=1e-8, atol=1e-14)


def test_the_alternatives_share_stage_1_and_part_where_their_laws_part(forks):
    fork = forks["example1"]
    first = {name: fork.rms(name, 1) for name in ("hybrid", "stay2", "open", "known_ar")}
    assert len(set(first.values())) == 1  # u = 0 until tN for all four, on the same paths
    assert fork.rms("hybrid", 2) == fork.rms("stay2", 2) != fork.rms("open", 2)
    assert fork.rms("oracle", 1)[0] < fork.rms("hybrid", 1)[0]  # the oracle acts from t0


def test_an_oracle_that_acts_in_stage_1_has_the_moments_the_moment_equations_give(scenarios, designs):
    scenario, design = scenarios["example1"], designs["example1"]
    laws, missing, _ = fork_laws(scenario, design)
    assert not missing
    gains = laws["oracle"].gains
    fast, reference = exact_moments(scenario, design, gains=gains), _exact_moments_by_ode(scenario, design, gains=gains)
    assert np.max(np.abs(fast.second - reference.second)) <= 1e-9 * np.max(np.abs(reference.second))
    # and acting in stage 1 tracks there, which the hybrid's u = 0 does not
    hybrid = exact_moments(scenario, design)
    assert fast.integral("e2", riemann=True)[0] < 0.95 * hybrid.integral("e2", riemann=True)[0]


@pytest.mark.parametrize("change, field", [({"adapt": True}, "adaptation.enabled")])
def test_a_fork_refuses_what_it_cannot_compare_by_field(scenarios, change, field):
    with pytest.raises(InputError) as info:
        run_fork(scenarios["example1"].replace(**change), 10)
    assert info.value.field == field


def test_the_compiled_kernel_refuses_a_reference_that_changes_by_field():
    with pytest.raises(InputError) as info:
        run_fork(load_scenario("example4"), 10, engine="numba")
    assert info.value.field == "reference.changes"
