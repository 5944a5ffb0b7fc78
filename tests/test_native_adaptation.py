"""The native FMUs beyond the paper: a reference that changes after tN (example4, example5), and the controller that
detects the change, re-learns the reference and re-designs (``--adapt``), against the Python adapting controller."""

import dataclasses

import numpy as np
import pytest

from fmu_hinf import load_scenario
from fmu_hinf.analysis.engine import simulate
from fmu_hinf.core.adaptation import AdaptationOptions
from fmu_hinf.core.errors import CosimulationError, InputError, NumericalError
from fmu_hinf.core.messages import REJECTED
from fmu_hinf.cosim.master import DESIGN_IN_FORCE, engine_agreement, run_cosimulation
from fmu_hinf.cosim.unit import Unit
from fmu_hinf.fmu.build import build_fmus
from fmu_hinf.fmu.interface import ADAPTATION_FIELDS

pytestmark = pytest.mark.slow
CHANGING = ("example4", "example5")
FMI = (2, 3)
ORDERINGS = ("gauss-seidel", "jacobi")


def relative(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), np.abs(b).max(), np.finfo(float).tiny))


@pytest.fixture(scope="session")
def changing():
    return {name: load_scenario(name) for name in CHANGING}


@pytest.fixture(scope="session")
def native_changing(tmp_path_factory, changing):
    """The native FMUs of example4 and example5, FMI 2.0 and 3.0: ``{(name, fmi): BuiltFmus}``."""
    return {(name, fmi): build_fmus(scenario, tmp_path_factory.mktemp(f"{name}-fmi{fmi}"), native=True, fmi=fmi,
                                    check=False)
            for name, scenario in changing.items() for fmi in FMI}


@pytest.fixture(scope="session")
def adapting(changing):
    return {name: scenario.replace(adapt=True) for name, scenario in changing.items()}


@pytest.fixture(scope="session")
def native_adapting(tmp_path_factory, adapting):
    """The native FMUs of example4 and example5 with --adapt, FMI 2.0 and 3.0: ``{(name, fmi): BuiltFmus}``."""
    return {(name, fmi): build_fmus(scenario, tmp_path_factory.mktemp(f"{name}-adapting-fmi{fmi}"), native=True,
                                    fmi=fmi, check=False)
            for name, scenario in adapting.items() for fmi in FMI}


class _Runs(dict):
    """The Python adapting controller's run of a scenario and an ordering (the numpy engine, the code the Python
    controller FMU runs), made when first asked for.

    Its designs (at tN and at each re-design) are a pure function of the samples they are given, and the samples are
    the reference's, which the ordering does not touch: so the second ordering's run takes the first one's designs
    for the same samples instead of computing them again (example5's six effort-weighted re-designs take half a
    minute in Python)."""

    def __init__(self, scenarios):
        super().__init__()
        self.scenarios = scenarios
        self.designs = {}

    def _design(self, name):
        from fmu_hinf.synthesis.pipeline import design_from_samples

        def design(plant, B3, Q, R, rho, times, samples, options=None, **keywords):
            key = (name, np.asarray(times, dtype=float).tobytes(), np.asarray(samples, dtype=float).tobytes())
            if key not in self.designs:
                try:
                    self.designs[key] = design_from_samples(plant, B3, Q, R, rho, times, samples, options, **keywords)
                except (InputError, NumericalError) as refused:  # a refused re-design, refused again
                    self.designs[key] = refused
            if isinstance(self.designs[key], Exception):
                raise self.designs[key]
            return self.designs[key]
        return design

    def __missing__(self, key):
        from unittest import mock
        name, ordering = key
        design = self._design(name)
        with mock.patch("fmu_hinf.dynamics.controller.design_from_samples", design), \
                mock.patch("fmu_hinf.dynamics.adaptation.design_from_samples", design):
            self[key] = simulate(self.scenarios[name], 1, control_delay=int(ordering == "jacobi"))
        return self[key]


@pytest.fixture(scope="session")
def python_adapting(adapting):
    return _Runs(adapting)


def _verdicts(design: dict) -> tuple:
    """What the certificates of a design say: H(P) <= 0 and M(P) > 0, for both stages."""
    return (design["cert2_max_eig"] <= 0, design["cert3_max_eig"] <= 0, design["cert2_min_eig_M"] > 0,
            design["cert3_min_eig_M"] > 0)


@pytest.mark.parametrize("ordering", ORDERINGS)
@pytest.mark.parametrize("fmi", FMI)
@pytest.mark.parametrize("name", CHANGING)
def test_the_native_adapting_controller_does_what_the_python_one_does(native_adapting, python_adapting, adapting,
                                                                    name, fmi, ordering):
    scenario, engine = adapting[name], python_adapting[name, ordering]
    result = run_cosimulation(scenario, native_adapting[name, fmi], ordering=ordering)
    # the same alarms, re-designs and refusals at the same times
    agreement = engine_agreement(scenario, result, engine)
    assert agreement["agrees"], (result.adaptation, agreement["engine"])
    redesigns = [event for event in engine.adaptation.events if event.kind == "redesign"]
    assert redesigns and result.adaptation[-1]["redesign_count"] == len(redesigns)
    # up to the first re-design the loop is the Python one's (the new gain takes over from the next point on) where
    # the tN design is unique: example4's; example5's effort-weighted K3 at tN lies in a flat valley (native and
    # Python gains differ by 1e-2 at the same ρ, as without adaptation), so its loop is the same up to T1
    times = result.trajectory.t
    first = int(np.searchsorted(times, redesigns[0].time - 1e-9))
    k1 = int(np.searchsorted(times, scenario.T1 - 1e-9))  # from here on u = K3 e
    ends = {"x": first + 1, "xr": first + 1, "u": first + 1} if name == "example4" else {"x": k1 + 1, "xr": k1 + 1,
                                                                                         "u": k1}
    for signal, end in ends.items():
        assert relative(getattr(result.trajectory, signal)[0, :end], getattr(engine, signal)[0, :end]) <= 1e-10, signal
    # the tN design and each re-design: the ρ its stage-3 gain attains, and what its certificates say
    logged = [entry for before, entry in zip([{"redesign_count": 0}] + result.adaptation, result.adaptation)
              if entry["redesign_count"] > before["redesign_count"]]
    assert result.adaptation[0]["rho_K3"] == pytest.approx(engine.design.stage3.rho_K3, rel=1e-6)
    assert _verdicts(result.adaptation[0]) == _verdicts(engine.design.summary()) == (True,) * 4
    for entry, event in zip(logged, redesigns, strict=True):
        assert entry["design_time"] == pytest.approx(event.time, abs=1e-9)
        assert entry["rho_K3"] == pytest.approx(event.detail["rho_K3"], rel=1e-6)
        assert _verdicts(entry) == _verdicts(event.detail) == (True,) * 4
    assert relative(result.trajectory.xr, engine.xr) <= 1e-12  # the reference does not depend on the controller


@pytest.mark.parametrize("fmi", FMI)
@pytest.mark.parametrize("name", CHANGING)
def test_the_native_reference_changes_where_the_engine_changes_it(native_changing, changing, name, fmi):
    # the same switch times on the grid, the same exact steps of each segment, the same jump (example5 at 3.5)
    scenario = changing[name]
    engine = simulate(scenario, 1)
    result = run_cosimulation(scenario, native_changing[name, fmi])
    assert relative(result.trajectory.xr, engine.xr) <= 1e-12


def test_a_change_out_of_order_is_refused_as_the_python_fmu_refuses_it(native_changing, python_adapting_fmus):
    # one message for both variants, naming the first change out of order (an adapting scenario's reference FMU is
    # the same as its scenario's)
    messages = []
    for fmus in (python_adapting_fmus, native_changing["example4", 2]):
        with Unit(fmus["reference"], "bad") as unit:
            with pytest.raises(CosimulationError):
                unit.initialize(0.0, parameters={"change_times[1]": 0.5})
            messages.append(next(message.text for message in unit.messages if "change_times" in message.text))
    assert messages[0] == messages[1] == ("change_times[1] = 0.5 rejected: the changes must come after tN = 1, in "
                                          "increasing order")


@pytest.mark.parametrize("fmi", FMI)
def test_regress_native_passes_for_all_five_built_in_scenarios(built_native, native_changing, changing, scenarios,
                                                               tmp_path, fmi):
    # the session's native builds, where regress looks for them (reused: they are current)
    import shutil
    from fmu_hinf.interop.regress import format_reports, regress
    everything = {**scenarios, **changing}
    for name in everything:
        built = built_native[name, fmi] if name in scenarios else native_changing[name, fmi]
        shutil.copytree(built.folder, tmp_path / f"{name}-native-fmi{fmi}")
    reports = regress(list(everything.values()), build_folder=tmp_path, native=True, fmi=fmi)
    text = format_reports(reports)
    assert text.count("passes") == 5 and "REGRESSED" not in text, text
    assert sorted(path.name for path in tmp_path.iterdir()) == sorted(f"{name}-native-fmi{fmi}" for name in everything)


@pytest.fixture(scope="session")
def python_adapting_fmus(tmp_path_factory, adapting):
    """example4's Python-source FMUs with --adapt: the Python adapting controller as an FMU."""
    return build_fmus(adapting["example4"], tmp_path_factory.mktemp("example4-adapting-python"), check=False)


DETECTOR_OUTPUTS = ("u", "alarm_count", "redesign_count", "refused_count", "design_time", "window_start",
                    "window_samples", "detector_mode", "detector_statistic", "Ar_hat", "K2", "K3", "rho_K3",
                    "cert2_max_eig", "cert3_max_eig", "stage", "samples_recorded")


def _drive(unit, run, times, start, steps):
    """Give the controller the engine's x and xr at each point from `start`, read every output, step: {name: rows}."""
    rows = {name: [] for name in DETECTOR_OUTPUTS}
    for k in range(start, start + steps):
        unit.set("x", run.x[0, k])
        unit.set("xr", run.xr[0, k])
        for name in DETECTOR_OUTPUTS:
            rows[name].append(np.ravel(unit.get(name)).astype(float))
        unit.do_step(times[k], times[k + 1] - times[k])
    return {name: np.array(values) for name, values in rows.items()}


COUNTS = ("alarm_count", "redesign_count", "refused_count", "window_samples", "detector_mode", "stage",
          "samples_recorded")


@pytest.mark.parametrize("fmi", FMI)
def test_every_output_of_the_native_adapting_controller_is_the_python_fmus(native_adapting, python_adapting_fmus,
                                                                         python_adapting, adapting, fmi):
    # both controller FMUs fed the same inputs over the whole run: the same counts, modes and windows at every point,
    # the same statistic and gains to rounding, the same ρ and certificate margins to 1e-6 (λmax(H1) = −ε is the
    # sum of terms far larger than ε, so it agrees to their rounding)
    scenario, run = adapting["example4"], python_adapting["example4", "gauss-seidel"]
    times = scenario.grid()
    outputs = []
    for fmus in (python_adapting_fmus, native_adapting["example4", fmi]):
        with Unit(fmus["controller"], "controller") as unit:
            unit.initialize(scenario.t0)
            outputs.append(_drive(unit, run, times, 0, times.size - 1))
    python, native = outputs
    for name in DETECTOR_OUTPUTS:
        if name in COUNTS:
            assert np.array_equal(python[name], native[name]), name
        else:
            assert relative(native[name], python[name]) <= (1e-6 if name in DESIGN_IN_FORCE else 1e-10), name
    assert python["redesign_count"][-1, 0] == 1 and set(python["detector_mode"][:, 0]) == {0, 1, 2, 3}


@pytest.mark.parametrize("fmi", FMI)
def test_the_native_adapting_controller_state_replays_bit_exactly_across_a_redesign(native_adapting, python_adapting,
                                                                                  adapting, fmi):
    scenario, run = adapting["example4"], python_adapting["example4", "gauss-seidel"]
    times = scenario.grid()
    save_at = int(np.searchsorted(times, 2.55 - 1e-9))  # before the alarm at 2.6 and the re-design at 2.75
    path = native_adapting["example4", fmi]["controller"]
    with Unit(path, "original") as unit, Unit(path, "copy") as copy:
        unit.initialize(scenario.t0)
        _drive(unit, run, times, 0, save_at)
        state = unit.save_state()
        first = _drive(unit, run, times, save_at, 40)
        unit.restore_state(state)
        replay = _drive(unit, run, times, save_at, 40)
        copy.initialize(scenario.t0)
        copy.restore_state(state)  # serialized: into another instance
        moved = _drive(copy, run, times, save_at, 40)
    for name in DETECTOR_OUTPUTS:
        assert np.array_equal(first[name], replay[name]) and np.array_equal(first[name], moved[name]), name
    redesigns = first["redesign_count"][:, 0]
    assert redesigns[0] == 0 and redesigns[-1] == 1  # the replay went across the re-design, and the blend after it


def test_a_host_that_changes_the_detectors_options_gets_the_threshold_they_ask_for(native_adapting, adapting):
    # calibration and false_alarm other than the build's: the FMU simulates their threshold itself, as the Python
    # controller does
    from fmu_hinf.cosim.master import Master
    scenario = adapting["example4"]
    options = {"calibration": 12, "false_alarm": 0.02}
    changed = scenario.replace(adaptation=dataclasses.replace(scenario.adaptation, **options))
    engine = simulate(changed, 1)
    with Master(scenario, native_adapting["example4", 2]) as master:
        master.initialize(parameters={"controller": options})
        trajectory, _ = master.run()
        log = list(master.adaptation_log)
    assert [entry["time"] for entry in log] == pytest.approx([event.time for event in engine.adaptation.events])
    assert relative(trajectory.x, engine.x) <= 1e-10
    assert [event.time for event in simulate(scenario, 1).adaptation.events] != [entry["time"] for entry in log]


REFUSED = [("false_alarm", 1.5), ("false_alarm", 0.0), ("detection_window", 0), ("calibration", 2),
           ("relearn_samples", 1), ("min_rank", 0), ("min_rank", 2), ("sample_period", 0.0), ("blend", -0.1)]


def test_a_bad_adaptation_parameter_is_refused_in_the_python_fmus_words(native_adapting, python_adapting_fmus,
                                                                        adapting):
    # the Python FMU checks AdaptationOptions; the native one the same rules in the same order, with the same texts
    def refusal(fmus, name, value):
        with Unit(fmus["controller"], "bad") as unit:
            with pytest.raises(CosimulationError):
                unit.initialize(0.0, parameters={name: value})
            return next(message.text for message in unit.messages if "rejected" in message.text).splitlines()[0]

    for name, value in REFUSED + [("use_given_gains", True)]:
        assert refusal(python_adapting_fmus, name, value) == refusal(native_adapting["example4", 2], name, value)
    # and the rules that need more than one state (example5: n = 3), against AdaptationOptions itself
    for name, value in (("calibration", 4), ("relearn_samples", 3)):
        scenario = adapting["example5"]
        with pytest.raises(InputError) as error:
            AdaptationOptions(**{**dataclasses.asdict(scenario.adapting), ADAPTATION_FIELDS[name]: value}).check(
                scenario.n)
        assert refusal(native_adapting["example5", 2], name, value) == REJECTED % (name, value, error.value)
    # beyond the native detector's storage (the Python FMU keeps any number)
    assert refusal(native_adapting["example4", 3], "relearn_samples", 300) == (
        "relearn_samples = 300 rejected: adaptation.samples: the native controller keeps at most 256 of them, got 300; "
        "use the Python-source FMUs for more")


@pytest.mark.parametrize("fmi, ordering", [(2, "gauss-seidel"), (3, "jacobi")])
def test_fmu_hinf_run_native_adapt_says_it_redesigned_as_the_engine_did(native_adapting, tmp_path, capsys, fmi,
                                                                         ordering):
    from fmu_hinf.app.cli import main
    assert main(["run", "example4", "--native", "--fmi", str(fmi), "--adapt", "--ordering", ordering, "--fmus",
                 str(native_adapting["example4", fmi].folder), "-o", str(tmp_path / "out"), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert f"native-fmi{fmi} FMUs" in out
    assert "adaptation at t = 2.6: alarms 1, re-designs 0, refused 0 (gains in force designed at t = 1)" in out
    assert "adaptation at t = 2.75: alarms 1, re-designs 1, refused 0 (gains in force designed at t = 2.75)" in out
    assert "the re-designs are the same as the numpy engine's on this path" in out
