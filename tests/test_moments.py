"""Exact moments: (★) on the designed gains, the worst-case identity, and agreement with Monte Carlo."""

import json

import numpy as np
import pytest

from conftest import EXAMPLES
from fmu_hinf.cli import main
from fmu_hinf.design import design_scenario
from fmu_hinf.moments import exact_moments
from fmu_hinf.montecarlo import run_monte_carlo
from fmu_hinf.scenario import load_scenario


@pytest.fixture(scope="module")
def designs():
    return {name: design_scenario(name) for name in EXAMPLES}


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("disturbance", ["scenario", "worst-case"])
def test_star_holds_for_the_designed_gains(designs, name, disturbance):
    design = designs[name]
    moments = exact_moments(name, design, model="design", control="continuous", disturbance=disturbance)
    for stage in (2, 3):
        lhs, rhs = moments.star(design.rho, stage)
        assert 0 < lhs <= rhs


@pytest.mark.parametrize("name", EXAMPLES)
def test_worst_case_turns_star_into_the_ito_identity(designs, name):
    # with v = v* and H(P) = −εI, Itô's formula gives LHS + E[x̃(T)'Px̃(T)] + ε∫E|x̃|² = RHS exactly
    design = designs[name]
    moments = exact_moments(name, design, model="design", control="continuous", disturbance="worst-case")
    for stage, terminal, z2, epsilon in (
            (2, moments.zPz_T1_stage2, moments.margin_integrals[0], design.stage2.epsilon),
            (3, moments.zPz_Tf_stage3, moments.margin_integrals[1], design.stage3.epsilon)):
        lhs, rhs = moments.star(design.rho, stage)
        assert (lhs + terminal + epsilon * z2) / rhs == pytest.approx(1.0, abs=1e-7)
        assert lhs / rhs > 0.97  # the bound is nearly attained: only the terminal term separates them


def test_monte_carlo_matches_exact_moments_on_example2(designs):
    # Milstein's weak error is O(h): at h = 0.01 the bias of E∫e'Qe is ~4 standard errors of 10⁴ paths,
    # at h = 0.002 it is well inside 1; both sides use the same left-point sums over the grid.
    scenario = load_scenario("example2").replace(h=0.002)
    mc = run_monte_carlo(scenario, 10_000)
    moments = exact_moments(scenario, mc.design)
    eqe, eqe_se = mc.expectation(mc.integrals["eQe"].sum(axis=1))
    assert abs(eqe - moments.integrals["riemann_eQe"].sum()) < 3 * eqe_se
    final, final_se = mc.expectation(mc.final_x2)
    assert abs(final - np.trace(moments.second[-1][:3, :3])) < 3 * final_se


@pytest.mark.parametrize("name", EXAMPLES)
def test_stage_wise_rms_error_decreases(name):
    rms, se = run_monte_carlo(name, 1000).stage_rms_e()
    assert rms[0] - 3 * se[0] > rms[1] + 3 * se[1] and rms[1] - 3 * se[1] > rms[2] + 3 * se[2]


def test_exact_moments_refuse_random_disturbances():
    from fmu_hinf.errors import InputError
    scenario = load_scenario("example1")
    data = scenario.to_dict()
    data["disturbances"]["v1"] = {"kind": "noise", "intensity": 0.1, "bandwidth": 2.0}
    from fmu_hinf.scenario import scenario_from_dict
    with pytest.raises(InputError) as info:
        exact_moments(scenario_from_dict(data))
    assert info.value.field == "disturbances.v1"


def test_montecarlo_cli_json(capsys):
    assert main(["montecarlo", "example1", "--paths", "400", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("paths", "stage_rms_e", "stage_rms_e_se", "star_lhs_mc", "star_rhs_mc", "star_lhs_exact",
                "star_rhs_exact"):
        assert key in data
    assert data["paths"] == 400 and len(data["stage_rms_e"]) == 3
    assert all(lhs <= rhs for lhs, rhs in zip(data["star_lhs_exact"], data["star_rhs_exact"]))
