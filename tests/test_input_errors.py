"""Bad input: one library exception type, naming the field and the reason. One test per case."""

import copy

import numpy as np
import pytest

from fmu_hinf.synthesis.pipeline import design_scenario
from fmu_hinf.core.errors import InfeasibleRho, InputError
from fmu_hinf.app.scenario_files import load_scenario, scenario_from_dict, scenario_to_dict


@pytest.fixture(scope="module")
def base():
    return scenario_to_dict(load_scenario("example2"))


def build(base, path, value):
    data = copy.deepcopy(base)
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return scenario_from_dict(data)


def expect(base, path, value, field, reason):
    with pytest.raises(InputError, match=reason) as info:
        build(base, path, value)
    assert info.value.field == field
    assert str(info.value).startswith(field + ":")


def test_round_trip_of_the_plain_data_form(base):
    scenario = scenario_from_dict(copy.deepcopy(base))
    assert scenario_to_dict(scenario) == base


def test_wrong_shape(base):
    expect(base, ("plant", "B"), [[1.0, 0.0, 0.0]], "plant.B", r"expected shape \(3, any\), got \(1, 3\)")


def test_not_square(base):
    expect(base, ("plant", "A"), [[1.0, 2.0]], "plant.A", "square")


def test_nan_entry(base):
    A = copy.deepcopy(base["plant"]["A"])
    A[1][2] = float("nan")
    expect(base, ("plant", "A"), A, "plant.A", "NaN or infinite")


def test_infinite_entry(base):
    expect(base, ("plant", "x0"), [3.0, float("inf"), 1.0], "plant.x0", "NaN or infinite")


def test_non_symmetric_R(base):
    expect(base, ("weights", "R"), [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "weights.R", "symmetric")


def test_R_not_positive_definite(base):
    expect(base, ("weights", "R"), np.diag([1.0, 0.0, 1.0]).tolist(), "weights.R", "positive definite")


def test_Q_not_positive_semidefinite(base):
    expect(base, ("weights", "Q"), np.diag([1.0, -0.1, 1.0]).tolist(), "weights.Q", "positive semidefinite")


def test_fewer_samples_than_states(base):
    data = copy.deepcopy(base)
    data["observation"] = {"times": [0.0, 0.05, 0.1], "Xr": [row[:3] for row in base["observation"]["Xr"]]}
    with pytest.raises(InputError, match=r"N = 2 difference samples for n = 3 states") as info:
        scenario_from_dict(data)
    assert info.value.field == "observation.Xr"


def test_non_increasing_times(base):
    times = list(base["observation"]["times"])
    times[5] = times[4]
    expect(base, ("observation", "times"), times, "observation.times", "strictly increasing")


def test_rho_not_positive(base):
    expect(base, ("rho",), 0.0, "rho", "must be > 0")
    expect(base, ("rho",), -1.0, "rho", "must be > 0")


def test_infeasible_rho_names_the_smallest_feasible_one():
    with pytest.raises(InputError, match=r"Theorem 2 meets every ρ above 0\.22829\d; the smallest ρ both stages meet is ") as info:
        design_scenario(load_scenario("example2"), rho=0.2)
    assert info.value.field == "rho"


def test_the_smallest_rho_an_infeasible_design_names_is_one_both_stages_meet_as_typed():
    # it named Theorem 2's 0.740278 on Example 1, where Theorem 3 then failed (its best gain attains 0.7402903)
    scenario = load_scenario("example1")
    for rho in (0.5, 0.740278, 0.74029):
        with pytest.raises(InfeasibleRho, match="the smallest ρ both stages meet is 0.740291$") as info:
            design_scenario(scenario, rho=rho)
        assert info.value.field == "rho" and info.value.smallest == 0.740291
    design = design_scenario(scenario, rho=0.740291)
    assert design.stage2.certificate.passed and design.stage3.certificate.passed


def test_stage_times_out_of_order(base):
    expect(base, ("stages", "T1"), 0.5, "stages.T1", "later than tN")
    expect(base, ("stages", "Tf"), 2.0, "stages.Tf", "later than T1")


def test_unknown_disturbance_kind(base):
    expect(base, ("disturbances", "v1"), {"kind": "chirp"}, "disturbances.v1.kind", "unknown kind")


def test_missing_disturbance_parameter(base):
    expect(base, ("disturbances", "v2"), {"kind": "sine", "amplitude": 1.0}, "disturbances.v2.frequency",
           "required")


def test_worst_case_must_be_chosen_for_all_signals(base):
    expect(base, ("disturbances", "v1"), {"kind": "worst-case"}, "disturbances.v1", "for all three")


def test_unknown_design_option(base):
    expect(base, ("design", "theorem3"), "largest", "design.theorem3", "unknown value")


def test_unknown_scenario_name():
    with pytest.raises(InputError, match="neither a built-in") as info:
        load_scenario("example9")
    assert info.value.field == "scenario"


def test_invalid_toml_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("rho = [1, \n")
    with pytest.raises(InputError, match="not valid TOML") as info:
        load_scenario(path)
    assert info.value.field == "scenario"


def test_toml_file_round_trip(tmp_path):
    source = scenario_to_dict(load_scenario("example1"))
    lines = []

    def emit(prefix, table):
        scalars = {key: value for key, value in table.items() if not isinstance(value, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        for key, value in scalars.items():
            lines.append(f"{key} = {toml(value)}")
        for key, value in table.items():
            if isinstance(value, dict):
                emit(f"{prefix}.{key}" if prefix else key, value)

    def toml(value):
        if isinstance(value, bool):
            return str(value).lower()
        if isinstance(value, str):
            return '"' + value + '"'
        if isinstance(value, list):
            return "[" + ", ".join(toml(item) for item in value) + "]"
        return repr(value)

    emit("", source)
    path = tmp_path / "copy.toml"
    path.write_text("\n".join(lines))
    assert scenario_to_dict(load_scenario(path)) == {**source, "name": "example1"}


@pytest.mark.parametrize("keywords, field, reason", [
    ({"paths": 0}, "paths", "at least 2"), ({"paths": 1}, "paths", r"at least 2 \(a standard error needs two\)"),
    ({"paths": 2.5}, "paths", "whole number"),
    ({"paths": 10, "chunk": 0}, "chunk", "at least 1")])
def test_monte_carlo_path_counts(keywords, field, reason):
    from fmu_hinf.analysis.montecarlo import run_monte_carlo
    with pytest.raises(InputError, match=reason) as info:
        run_monte_carlo(load_scenario("example1"), **keywords)
    assert info.value.field == field


def test_simulate_path_count():
    from fmu_hinf.analysis.engine import simulate
    with pytest.raises(InputError, match="at least 0") as info:
        simulate(load_scenario("example1"), 2, first_path=-1)
    assert info.value.field == "first_path"


@pytest.mark.parametrize("path, value, field", [
    (("plant", "x0"), [1e300, 0.0, 0.0], "plant.x0"),
    (("observation", "Xr"), "huge sample", "observation.Xr"),
    (("rho",), 1e300, "rho"),
])
def test_a_value_whose_products_would_overflow_is_refused_before_it_reaches_inf(base, path, value, field):
    # such values used to pass validation, then run into inf inside solve_ivp, or a certificate "passed" with
    # an infinite residual
    if value == "huge sample":
        value = copy.deepcopy(base["observation"]["Xr"])
        value[0][3] = 1e300
    expect(base, path, value, field, "beyond 1e\\+50, where products overflow; rescale the units")


def test_a_design_at_an_overflowing_rho_is_refused_naming_rho():
    with pytest.raises(InputError, match="beyond 1e\\+50") as info:
        design_scenario(load_scenario("example1"), rho=1e300)
    assert info.value.field == "rho"


@pytest.mark.parametrize("changes", [{"Tf": 1e9}, {"h": 1e-300}])
def test_a_horizon_of_too_many_steps_is_refused_before_anything_is_allocated(base, changes):
    data = copy.deepcopy(base)
    data["stages"].update(changes)
    with pytest.raises(InputError, match="steps; at most 1,000,000") as info:
        scenario_from_dict(data)
    assert info.value.field == "stages.h"


def test_work_beyond_this_machines_memory_is_refused_before_anything_is_allocated():
    from fmu_hinf.analysis.engine import simulate
    from fmu_hinf.analysis.montecarlo import run_monte_carlo
    scenario = load_scenario("example1")
    with pytest.raises(InputError, match="more than half of this machine's") as info:
        run_monte_carlo(scenario, 10**9, chunk=10**9)
    assert info.value.field == "chunk" and "chunks of 1,000,000,000 paths" in info.value.reason
    with pytest.raises(InputError, match=r"at most 2,147,483,647 \(a path's index is an FMI Integer") as info:
        run_monte_carlo(scenario, 10**12)
    assert info.value.field == "paths"
    with pytest.raises(InputError, match="kept paths of 600 steps need about") as info:
        simulate(scenario, 10**9)
    assert info.value.field == "paths"
