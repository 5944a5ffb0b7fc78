"""Exact moments: (★) on the designed gains, the worst-case identity, and agreement with Monte Carlo."""

import json

import numpy as np
import pytest

from conftest import EXAMPLES
from fmu_hinf.analysis.moments import _exact_moments_by_ode, exact_moments, scheme_moments
from fmu_hinf.analysis.montecarlo import run_monte_carlo
from fmu_hinf.app.cli import main
from fmu_hinf.app.scenario_files import scenario_from_dict, scenario_to_dict
from fmu_hinf.core.errors import InputError


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("disturbance", ["scenario", "worst-case"])
def test_star_holds_for_the_designed_gains(scenarios, designs, name, disturbance):
    design = designs[name]
    moments = exact_moments(scenarios[name], design, model="design", control="continuous", disturbance=disturbance)
    for stage in (2, 3):
        lhs, rhs = moments.star(design.rho, stage)
        assert 0 < lhs <= rhs


SETTINGS = [{}, {"model": "design", "control": "continuous"}, {"disturbance": "worst-case"},
            {"disturbance": "worst-case", "model": "design", "control": "continuous"}]


@pytest.mark.parametrize("name", [EXAMPLES[0], *(pytest.param(name, marks=pytest.mark.slow) for name in EXAMPLES[1:])])
def test_the_propagated_moments_equal_the_integrated_moment_equations(scenarios, designs, name):
    # one matrix exponential per stage and step length against solve_ivp on every step (rtol 1e-11)
    for settings in SETTINGS:
        fast = exact_moments(scenarios[name], designs[name], **settings)
        reference = _exact_moments_by_ode(scenarios[name], designs[name], **settings)
        for got, want in ((fast.mean, reference.mean), (fast.second, reference.second), (fast.z2, reference.z2),
                          (fast.integrals, reference.integrals), (fast.riemann, reference.riemann)):
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
            assert np.nanmax(np.abs(got - want)) <= 1e-9 * np.nanmax(np.abs(want)), settings
        assert fast.terminal == pytest.approx(reference.terminal, rel=1e-9)


@pytest.mark.parametrize("name", EXAMPLES)
def test_worst_case_turns_star_into_the_ito_identity(scenarios, designs, name):
    # with v = v* and H(P) = −εI, Itô's formula gives LHS + E[x̃(T)'Px̃(T)] + ε∫E|x̃|² = RHS exactly
    design = designs[name]
    moments = exact_moments(scenarios[name], design, model="design", control="continuous", disturbance="worst-case")
    for stage, terminal, epsilon in ((2, "T1_stage2", design.stage2.epsilon), (3, "Tf_stage3", design.stage3.epsilon)):
        lhs, rhs = moments.star(design.rho, stage)
        assert (lhs + moments.terminal[terminal] + epsilon * moments.z2[stage - 1]) / rhs == pytest.approx(1.0, abs=1e-7)
        assert lhs / rhs > 0.97  # the bound is nearly attained: only the terminal term separates them


@pytest.mark.slow
def test_monte_carlo_matches_exact_moments_on_example2_at_a_small_step(scenarios):
    # Milstein's weak error is O(h): at h = 0.01 the bias of E∫e'Qe is ~4 standard errors of 10⁴ paths,
    # at h = 0.002 it is well inside 1; both sides use the same left-point sums over the grid.
    scenario = scenarios["example2"].replace(h=0.002)
    mc = run_monte_carlo(scenario, 10_000)
    moments = exact_moments(scenario, mc.design)
    eqe, eqe_se = mc.integral("eQe", stages=(1, 2, 3))
    assert abs(eqe - moments.integral("eQe", riemann=True).sum()) < 3 * eqe_se
    final, final_se = mc.final_x2()
    assert abs(final - np.trace(moments.second[-1][:3, :3])) < 3 * final_se


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("scheme", ["milstein", "em"])
def test_monte_carlo_agrees_with_the_moments_of_its_own_scheme_at_the_scenarios_step(scenarios, designs, name, scheme):
    scenario, design = scenarios[name], designs[name]
    mc = run_monte_carlo(scenario, 20_000, scheme=scheme, design=design)
    moments = scheme_moments(scenario, design, scheme=scheme)
    for quantity in ("e2", "eQe", "uRu"):
        value, se = mc.integral(quantity, stages=(1, 2, 3))
        assert abs(value - moments.integral(quantity).sum()) < 3 * se, (quantity, value, se)
    final, final_se = mc.final_x2()
    assert abs(final - np.trace(moments.second[-1][:scenario.n, :scenario.n])) < 3 * final_se
    # and the mean is exact: no sampling error separates it from the Monte Carlo mean but the noise's
    spread = np.sqrt(np.maximum(np.diagonal(mc.second - np.einsum("ki,kj->kij", mc.mean, mc.mean), axis1=1, axis2=2),
                                1e-300))
    assert np.all(np.abs(mc.mean - moments.mean) <= 4 * spread / np.sqrt(mc.paths) + 1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("name", EXAMPLES)
def test_stage_wise_rms_error_decreases(scenarios, name):
    rms, se = run_monte_carlo(scenarios[name], 1000).stage_rms_e()
    assert rms[0] - 3 * se[0] > rms[1] + 3 * se[1] and rms[1] - 3 * se[1] > rms[2] + 3 * se[2]


def test_exact_moments_refuse_random_disturbances(scenarios, designs):
    data = scenario_to_dict(scenarios["example1"])
    data["disturbances"]["v1"] = {"kind": "noise", "intensity": 0.1, "bandwidth": 2.0}
    with pytest.raises(InputError) as info:
        exact_moments(scenario_from_dict(data), designs["example1"])
    assert info.value.field == "disturbances.v1"


def test_montecarlo_cli_json(capsys):
    assert main(["montecarlo", "example1", "--paths", "400", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("paths", "stage_rms_e", "stage_rms_e_se", "star_lhs_mc", "star_rhs_mc", "star_lhs_exact",
                "star_rhs_exact"):
        assert key in data
    assert data["paths"] == 400 and len(data["stage_rms_e"]) == 3
    assert all(lhs <= rhs for lhs, rhs in zip(data["star_lhs_exact"], data["star_rhs_exact"]))
    # the weak error is the scheme's exact moments less the continuous-time loop's, quantity by quantity
    weak = data["weak_error"]
    assert weak["E_x_Tf_squared"] == pytest.approx(data["E_x_Tf_squared_scheme"] - data["E_x_Tf_squared_exact"])
    for index in range(2):
        assert weak["star_lhs"][index] == pytest.approx(data["star_lhs_scheme"][index] - data["star_lhs_exact"][index])
    assert weak["stage_rms_e"] == pytest.approx(np.subtract(data["stage_rms_e_scheme"], data["stage_rms_e_exact"]))
