"""The FMUs: model descriptions, loading anywhere, independence, state replay, faults."""

import json
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

from conftest import EXAMPLES
from fmu_hinf.analysis.engine import simulate
from fmu_hinf.analysis.noise import exogenous_inputs
from fmu_hinf.core.errors import CosimulationError
from fmu_hinf.cosim.unit import Unit
from fmu_hinf.fmu.build import validate
from fmu_hinf.fmu.interface import INTERFACES

pytestmark = pytest.mark.slow
ROLES = tuple(INTERFACES)
DISCARD, ERROR = 2, 3


def model_description(path):
    with zipfile.ZipFile(path) as archive:
        return ET.fromstring(archive.read("modelDescription.xml"))


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("role", ROLES)
def test_validate_fmu_reports_no_problems(built, name, role):
    assert validate(built[name][role]) == []


@pytest.mark.parametrize("role", ROLES)
def test_every_variable_has_a_description_and_flags_are_true(built, scenarios, role):
    root = model_description(built["example2"][role])
    variables = root.findall("ModelVariables/ScalarVariable")
    assert variables and all(v.get("description") for v in variables)
    cosim = root.find("CoSimulation").attrib
    assert cosim["canGetAndSetFMUstate"] == cosim["canSerializeFMUstate"] == "true"
    assert cosim["canHandleVariableCommunicationStepSize"] == "true"
    assert cosim["canBeInstantiatedOnlyOncePerProcess"] == "false"
    experiment = root.find("DefaultExperiment").attrib
    scenario = scenarios["example2"]
    assert float(experiment["stopTime"]) == scenario.Tf and float(experiment["stepSize"]) == scenario.h


def test_outputs_declare_their_true_dependencies(built):
    def dependencies(role):
        root = model_description(built["example2"][role])
        names = [v.get("name") for v in root.findall("ModelVariables/ScalarVariable")]
        return {names[int(u.get("index")) - 1]: [names[int(i) - 1] for i in u.get("dependencies").split()]
                for u in root.findall("ModelStructure/Outputs/Unknown")}
    plant = dependencies("plant")
    assert set(plant) == {"x[1]", "x[2]", "x[3]"} and all(deps == [] for deps in plant.values())
    controller = dependencies("controller")
    inputs = ["x[1]", "x[2]", "x[3]", "xr[1]", "xr[2]", "xr[3]"]
    assert controller["u[1]"] == inputs and controller["v_worst[2]"] == inputs
    # the stage, the samples and the design change when the inputs complete the communication point at tN
    assert controller["stage"] == inputs and controller["K3[1,1]"] == inputs


def test_a_built_fmu_runs_in_a_fresh_process_outside_the_repo_without_the_package(built, scenarios, tmp_path):
    plant, controller = built["example1"]["plant"], built["example1"]["controller"]
    run = simulate(scenarios["example1"], 1)
    inputs = {"time": run.t.tolist(), "x": run.x[0, :, 0].tolist(), "xr": run.xr[0, :, 0].tolist()}
    script = textwrap.dedent(f"""
        import json, sys
        import numpy as np
        sys.modules["fmu_hinf"] = None          # the installed package must not be needed
        from fmpy import simulate_fmu
        plant = simulate_fmu({str(plant)!r}, stop_time=0.1, output_interval=0.01,
                             start_values={{"dW": 0.01, "u[1]": 1.0}})
        data = json.loads({json.dumps(json.dumps(inputs))})
        signals = np.array(list(zip(data["time"], data["x"], data["xr"])),
                           dtype=[("time", float), ("x[1]", float), ("xr[1]", float)])
        ctl = simulate_fmu({str(controller)!r}, stop_time=1.2, output_interval=0.01, input=signals,
                           output=["stage", "u[1]"])
        print(json.dumps({{"x": plant["x[1]"].tolist(), "stage": ctl["stage"].tolist()}}))
    """)
    result = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True,
                            timeout=300, env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout.strip().splitlines()[-1])
    assert data["x"][0] == 3.0 and data["x"][-1] != 3.0
    assert data["stage"][0] == 1 and data["stage"][-1] == 2  # recorded its samples and designed at tN = 1


def test_two_instances_of_one_fmu_are_independent(every_variant):
    path = every_variant["example1"]["plant"]
    with Unit(path, "first") as first, Unit(path, "second") as second:
        first.initialize(0.0)
        second.initialize(0.0)
        first.set("dW", 0.1)
        second.set("dW", -0.1)
        for k in range(5):
            first.do_step(0.01 * k, 0.01)
        second.do_step(0.0, 0.01)
        assert first.get("x") != second.get("x")
        assert second.get("x") == pytest.approx(3.0 + (-2 * 3.0) * 0.01 + 0.16 * 3.0 * -0.1
                                                + 0.5 * 0.16 * 0.16 * 3.0 * (0.01 - 0.01), rel=1e-12)


def test_fmus_of_two_scenarios_and_all_four_roles_coexist_in_one_process(every_variant, scenarios):
    from fmu_hinf.cosim.master import run_cosimulation
    one = run_cosimulation(scenarios["example1"], every_variant["example1"], exogenous="fmu")
    two = run_cosimulation(scenarios["example2"], every_variant["example2"], exogenous="fmu")
    again = run_cosimulation(scenarios["example1"], every_variant["example1"], exogenous="fmu")
    assert np.array_equal(one.trajectory.x, again.trajectory.x)
    assert two.trajectory.x.shape[2] == 3 and one.trajectory.x.shape[2] == 1


def drive(unit, role, scenario, steps, start, inputs):
    """Step one FMU over grid points start … start+steps with recorded inputs; return its outputs."""
    times = scenario.grid()
    outputs = {"plant": "x", "reference": "xr", "exogenous": "dW", "controller": "u"}[role]
    values = []
    for k in range(start, start + steps):
        for name, series in inputs.items():
            unit.set(name, series[k])
        row = [np.atleast_1d(unit.get(outputs))]
        if role == "controller":
            row += [np.atleast_1d(unit.get(name)) for name in ("stage", "K2", "v_worst")]
        values.append(np.concatenate([np.ravel(r) for r in row]))
        unit.do_step(times[k], times[k + 1] - times[k])
    return np.array(values)


@pytest.mark.parametrize("role", ROLES)
def test_state_replay_is_bit_exact(every_variant, scenarios, role):
    name = "example1" if role == "controller" else "example2"
    scenario = scenarios[name]
    times = scenario.grid()
    run = simulate(scenario, 1)
    noise = exogenous_inputs(scenario, times, 1)
    series = {
        "plant": {"u": run.u[0], "v1": noise.v["v1"], "v2": noise.v["v2"], "dW": noise.dW[0]},
        "reference": {"v3": noise.v["v3"]},
        "exogenous": {},
        "controller": {"x": run.x[0], "xr": run.xr[0]},
    }[role]
    save_at = int(np.searchsorted(times, scenario.tN)) - 3  # the controller crosses tN after the save
    path = every_variant[name][role]
    with Unit(path, "original") as unit, Unit(path, "copy") as copy:
        unit.initialize(scenario.t0)
        drive(unit, role, scenario, save_at, 0, series)
        state = unit.save_state()
        first = drive(unit, role, scenario, 12, save_at, series)
        unit.restore_state(state)
        replay = drive(unit, role, scenario, 12, save_at, series)
        copy.initialize(scenario.t0)
        copy.restore_state(state)  # a serialised state also moves to another instance
        moved = drive(copy, role, scenario, 12, save_at, series)
    assert np.array_equal(first, replay) and np.array_equal(first, moved)
    if role == "controller":
        assert first[0, 1] == 1 and first[-1, 1] == 2  # the replay went across tN: samples, estimate, design


def faulty_unit(fmus, role="plant", **kwargs):
    unit = Unit(fmus["example1"][role], f"fault-{role}", **kwargs)
    unit.initialize(0.0)
    return unit


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_a_non_finite_input_is_discarded_with_a_message(every_variant, value):
    with faulty_unit(every_variant) as unit:
        with pytest.raises(CosimulationError) as info:
            unit.set("dW", value)
        assert info.value.status == DISCARD
        assert "dW" in unit.messages[-1].text and "must be finite" in unit.messages[-1].text
        assert "dW" in str(info.value)  # the FMU's reason is in the error
        assert unit.get("dW") == 0.0  # the previous value is kept
        unit.do_step(0.0, 0.01)  # and the FMU carries on


@pytest.mark.parametrize("step", [0.0, -0.01])
def test_a_non_positive_step_size_is_an_error_with_a_message(every_variant, step):
    with faulty_unit(every_variant) as unit:
        with pytest.raises(CosimulationError) as info:
            unit.do_step(0.0, step)
        assert info.value.status == ERROR
        assert "step size must be > 0" in unit.messages[-1].text


@pytest.mark.parametrize("role, name, value, reason", [
    ("plant", "scheme", 7, "choose one of 1 = milstein"),
    ("controller", "method", 9, "choose one of 1 = riccati (Newton's method on the Riccati equation, no SDP "
                                "solver), 2 = lmi"),
    ("controller", "rho", -1.0, "must be > 0"),
    ("exogenous", "h", 0.0, "must be > 0"),
])
def test_a_setter_given_a_bad_value_is_an_error_with_a_message(every_variant, role, name, value, reason):
    unit = Unit(every_variant["example1"][role], "bad-value")
    with unit:
        unit.enter_initialization(0.0)
        with pytest.raises(CosimulationError) as info:
            unit.set(name, value)
        assert info.value.status == ERROR
        assert reason in unit.messages[-1].text


BOUNDED = [(role, variable) for role, interface in INTERFACES.items() for variable in interface.variables
           if variable.bound is not None]


@pytest.mark.slow
@pytest.mark.parametrize("role, variable", BOUNDED, ids=[f"{role}-{variable.name}" for role, variable in BOUNDED])
def test_every_bound_of_the_interface_table_refuses_with_its_message_in_every_variant(every_variant, scenarios, role,
                                                                                        variable):
    # the checks were written by hand in each slave and each model.c, and read differently (rho = -1.0 / -1)
    bound = variable.bound
    limit = scenarios["example1"].tN if bound.limit == "t_obs" else bound.limit
    outside = limit - (0.5 if bound.strict else 1.0)
    typed = (lambda value: value) if variable.type == "Real" else int  # noqa: E731
    with Unit(every_variant["example1"][role], "inside") as unit:
        unit.enter_initialization(0.0)
        unit.set(variable.name, typed(limit + 1))  # taken
    with Unit(every_variant["example1"][role], "outside") as unit:
        unit.enter_initialization(0.0)
        with pytest.raises(CosimulationError):
            unit.set(variable.name, typed(outside))
        assert unit.messages[-1].text == bound.refusal(variable.name, outside, limit)


def test_a_failed_design_is_an_error_with_its_reason_even_without_logging(every_variant, scenarios):
    # ρ = 0.1 is infeasible for Theorem 2: the design at tN fails inside the controller
    scenario = scenarios["example1"]
    with Unit(every_variant["example1"]["controller"], "infeasible", logging_on=False) as unit:
        unit.initialize(0.0, parameters={"rho": 0.1})
        times = scenario.grid()
        run = simulate(scenario, 1)
        with pytest.raises(CosimulationError) as info:
            for k in range(times.size - 1):
                unit.set("x", run.x[0, k])
                unit.set("xr", run.xr[0, k])
                unit.do_step(times[k], times[k + 1] - times[k])
        assert info.value.status == ERROR
        text = unit.messages[-1].text
        assert "Theorem 2 meets every ρ above 0.740278; the smallest ρ both stages meet is 0.740291" in text
        # the Python-source FMUs add the traceback of the exception (the native ones have none)
        assert ("Traceback" in text) == (every_variant["example1"].variant == "python")
        assert times[k] == scenario.tN


@pytest.mark.parametrize("role, parameters, output", [("reference", {"Ar": 1e4, "replay": False}, "xr"),
                                                       ("plant", {"A": 1e40}, "x")], ids=["reference", "plant"])
def test_a_unit_whose_output_overflows_says_so_at_that_step_and_stops(every_variant, role, parameters, output):
    # a diverging reference returned xr = nan, the plant x = inf, both with OK (the Python FMUs with numpy's
    # overflow warning): now the step that makes an output not a number is an error naming the unit and the time
    path = every_variant["example1"][role]
    with Unit(path, "diverging") as unit:
        unit.initialize(0.0, parameters=parameters)
        with pytest.raises(CosimulationError) as info:
            for k in range(400):
                if role == "plant":
                    unit.set("dW", 0.01)
                unit.do_step(k * 0.01, 0.01)
        assert info.value.status == ERROR
        identifier = INTERFACES[role].model_identifier
        assert unit.messages[-1].text == (f"{output} is not finite at t = {k * 0.01 + 0.01:g}: {identifier} diverges "
                                          "beyond what a double holds (check its parameters and inputs)")
        assert not np.all(np.isfinite(unit.get(output)))  # the values of the failed step, for debugging
        with pytest.raises(CosimulationError):
            unit.do_step(k * 0.01, 0.01)


def test_calls_the_standard_forbids_are_errors_with_a_message(every_variant):
    # after an error FMI lets the host read values, restore a state saved before or reset, nothing else (the native
    # FMUs hold to it): each refused call here is followed by the restore of the state before it
    with Unit(every_variant["example1"]["controller"], "strict") as unit:
        def refused(call, *texts, recover=None):
            state = None if recover else unit.save_state()
            with pytest.raises(CosimulationError):
                call()
            assert all(text in unit.messages[-1].text for text in texts), unit.messages[-1].text
            recover() if recover else unit.restore_state(state)

        refused(lambda: unit.do_step(0.0, 0.01), "DoStep refused", "after initialization",  # before initialization
                recover=unit.reset)
        unit.enter_initialization(0.0)
        refused(lambda: unit.set("T1", 0.5), "must come after tN = 1",  # before tN: stage 2 would be skipped
                recover=lambda: (unit.reset(), unit.enter_initialization(0.0)))
        unit.call(f"{unit.prefix}ExitInitializationMode")
        refused(lambda: unit.set("u", [1.0]), "is an output")
        refused(lambda: unit.set("rho", 2.0), "fixed parameter")  # a fixed parameter after initialization
        assert float(unit.get("rho")) == 0.9
        unit.do_step(0.0, 0.01)
        refused(lambda: unit.do_step(0.5, 0.01), "steps must follow each other")  # time out of order
        unit.do_step(0.01, 0.01)  # and it carries on where it was
        unit.call(f"{unit.prefix}Terminate")
        refused(lambda: unit.do_step(0.02, 0.01), "the FMU is terminated")  # after terminate
