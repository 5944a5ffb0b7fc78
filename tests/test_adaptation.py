"""A reference that changes, and the controller that detects it, re-learns, re-designs and switches."""

import dataclasses

import numpy as np
import pytest

from fmu_hinf import load_scenario
from fmu_hinf.analysis.adaptation import adaptation_study, false_alarm_study, oracle_switches
from fmu_hinf.analysis.closed_loop import closed_loop
from fmu_hinf.analysis.engine import simulate
from fmu_hinf.analysis.montecarlo import run_monte_carlo
from fmu_hinf.app.scenario_files import scenario_from_dict, scenario_to_dict
from fmu_hinf.core.adaptation import CALIBRATING, MONITORING, AdaptationOptions, detection_threshold, window_statistics
from fmu_hinf.core.errors import InputError
from fmu_hinf.core.signals import parse_signal
from fmu_hinf.dynamics.sde import ReferenceSchedule
from fmu_hinf.fmu.interface import CONTROLLER, REFERENCE, dimensions


@pytest.fixture(scope="module")
def example4():
    return load_scenario("example4")


@pytest.fixture(scope="module")
def adapting(example4):
    return example4.replace(adapt=True)


def noisy_reference(scenario, intensity=0.05):
    """The scenario with v3 = band-limited noise: every path's reference, and its detector, differ."""
    v3 = parse_signal("v3", {"kind": "noise", "intensity": intensity, "bandwidth": 50.0}, scenario.B3.shape[1])
    return scenario.replace(disturbances={**scenario.disturbances, "v3": v3})


# -- the scenario -------------------------------------------------------------------------------
@pytest.mark.parametrize("change, field", [
    ({"time": 0.5, "Ar": [[-0.2]]}, "reference.changes[1].time"),      # before tN
    ({"time": 20.0, "Ar": [[-0.2]]}, "reference.changes[1].time"),     # after Tf
    ({"time": 3.0, "Ar": [[-0.2, 1.0]]}, "reference.changes[1].Ar"),
    ({"time": 3.0, "Ar": [[-0.2]], "B3": [[1.0, 2.0]]}, "reference.changes[1].B3"),
    ({"time": 3.0, "Ar": [[-0.2]], "xr": [1.0, 2.0]}, "reference.changes[1].xr"),
    ({"time": 3.0, "Ar": [[-0.2]], "speed": 2}, "reference.changes[1].speed"),
    ({"Ar": [[-0.2]]}, "reference.changes[1].time"),
])
def test_a_bad_change_is_refused_by_its_field(example4, change, field):
    data = scenario_to_dict(example4)
    data["reference"]["changes"] = [change]
    with pytest.raises(InputError) as error:
        scenario_from_dict(data)
    assert error.value.field == field


def test_changes_must_come_in_order(example4):
    data = scenario_to_dict(example4)
    data["reference"]["changes"] = [{"time": 4.0, "Ar": [[-0.2]]}, {"time": 3.0, "Ar": [[-0.1]]}]
    with pytest.raises(InputError, match="reference.changes.2..time: must be later than 4"):
        scenario_from_dict(data)


@pytest.mark.parametrize("options, field", [
    ({"false_alarm": 1.0}, "adaptation.false_alarm"),
    ({"false_alarm": 0.0}, "adaptation.false_alarm"),
    ({"window": 0}, "adaptation.window"),
    ({"calibration": 2}, "adaptation.calibration"),
    ({"samples": 1}, "adaptation.samples"),
    ({"min_rank": 2}, "adaptation.min_rank"),           # n = 1
    ({"period": 0.055}, "adaptation.period"),           # not a multiple of h = 0.01
    ({"blend": -1.0}, "adaptation.blend"),
    ({"enabled": "yes"}, "adaptation.enabled"),
    ({"redesign": 1}, "adaptation.redesign"),
    ({"speed": 2}, "adaptation.speed"),
])
def test_bad_adaptation_options_are_refused_by_their_field(example4, options, field):
    data = scenario_to_dict(example4)
    data["adaptation"] = {**data.get("adaptation", {}), "enabled": True, **options}
    with pytest.raises((InputError, TypeError)) as error:
        scenario_from_dict(data)
    if isinstance(error.value, InputError):
        assert error.value.field == field
    else:  # an unknown key of the table
        assert "speed" in str(error.value)


def test_a_calibration_must_exceed_n_plus_one_for_the_covariance():
    with pytest.raises(InputError, match="adaptation.calibration: must exceed n . 1 = 7"):
        load_scenario("example3").replace(adaptation=AdaptationOptions(enabled=True, calibration=7))
    assert load_scenario("example3").replace(adaptation=AdaptationOptions(calibration=7)).adapting.calibration == 7


def test_a_scenario_with_changes_round_trips_through_its_file_layout(example4):
    data = scenario_to_dict(example4.replace(adaptation=AdaptationOptions(enabled=True, window=3)))
    again = scenario_from_dict(data)
    assert again.adaptation == AdaptationOptions(enabled=True, window=3)
    assert [(c.time, c.Ar.tolist()) for c in again.changes] == [(c.time, c.Ar.tolist()) for c in example4.changes]
    assert again.adapting.period == 0.05 and again.adapting.samples == 21  # defaults filled in for the scenario


def test_adaptation_is_off_unless_asked_for(example4):
    assert not example4.adaptation.enabled
    run = simulate(example4, 2)
    assert run.adaptation is None


def test_an_adapting_controller_refuses_the_worst_case_and_precomputed_gains(example4):
    worst = {name: parse_signal(name, "worst-case", signal.size) for name, signal in example4.disturbances.items()}
    with pytest.raises(InputError, match="adaptation.enabled"):
        example4.replace(disturbances=worst, adapt=True)


# -- the reference ------------------------------------------------------------------------------
def test_the_reference_switches_its_matrix_at_the_change_and_jumps_where_told():
    schedule = ReferenceSchedule([2.0], [[[-1.0]], [[-0.1]]], [[[1.0]], [[1.0]]], [np.array([5.0])])
    assert schedule.at(1.99).Ar[0, 0] == -1.0 and schedule.at(2.0).Ar[0, 0] == -0.1
    zero = np.zeros(1)
    before = schedule.next(np.array([1.0]), zero, 1.98, 0.01)
    assert before[0] == pytest.approx(np.exp(-0.01))
    assert schedule.next(np.array([1.0]), zero, 1.99, 0.01)[0] == 5.0      # the change at 2.0 sets xr there
    assert schedule.next(np.array([5.0]), zero, 2.0, 0.01)[0] == pytest.approx(5.0 * np.exp(-0.001))


def test_the_engine_simulates_the_changed_reference(example4):
    run = simulate(example4, 1)
    times = run.t
    k = int(np.searchsorted(times, 2.5 - 1e-9))
    # no v3 noise worth mentioning: the reference decays with Ar = -1 before 2.5 and with -0.05 after it
    ratio_before = run.xr[0, k, 0] / run.xr[0, k - 10, 0]
    ratio_after = run.xr[0, k + 10, 0] / run.xr[0, k, 0]
    assert ratio_before == pytest.approx(np.exp(-0.1), rel=2e-3)
    assert ratio_after == pytest.approx(np.exp(-0.005), rel=2e-3)


def test_the_compiled_kernel_and_the_exact_moments_refuse_a_changing_reference(example4, adapting):
    design = run_monte_carlo(example4, 2, engine="numpy").design
    with pytest.raises(InputError) as error:
        closed_loop(example4, design)
    assert error.value.field == "reference.changes"
    with pytest.raises(InputError):
        run_monte_carlo(example4, 4, engine="numba")


# -- the detector ---------------------------------------------------------------------------------
@pytest.mark.parametrize("n, calibration, window", [(1, 20, 4), (3, 12, 2)])
def test_the_threshold_gives_the_false_alarm_rate_it_is_asked_for(n, calibration, window):
    alpha = 0.05
    threshold = detection_threshold(n, calibration, window, alpha)
    draws = np.random.default_rng(99).standard_normal((100_000, calibration + window, n)) * 3.0 + 7.0
    rate = float((window_statistics(draws[:, :calibration], draws[:, calibration:]) > threshold).mean())
    # any mean and scale: the statistic is pivotal
    assert abs(rate - alpha) < 3 * np.sqrt(alpha * (1 - alpha) / 100_000)


def test_the_detector_finds_the_change_and_the_redesign_learns_the_new_reference(adapting):
    run = simulate(adapting, 8)
    adaptation = run.adaptation
    alarms = [event for event in adaptation.events if event.kind == "alarm"]
    redesigns = [event for event in adaptation.events if event.kind == "redesign"]
    assert sorted({event.path for event in alarms}) == list(range(8))
    assert all(2.5 < event.time <= 2.5 + 2 * adapting.adapting.window * adapting.adapting.period for event in alarms)
    assert all(event.detail["cert2_max_eig"] <= 0 and event.detail["cert3_max_eig"] <= 0 for event in redesigns)
    assert np.allclose(adaptation.Ar_hat[:, 0, 0], -0.05, atol=0.01)
    # the gains in force are the re-design's: the tN design's K3 is about a third of them
    assert np.all(adaptation.K3[:, 0, 0] < 2 * run.design.K3[0, 0])
    assert set(adaptation.mode) <= {CALIBRATING, MONITORING}


def test_a_redesign_whose_certificate_cannot_pass_keeps_the_certified_gains_and_says_why(example4):
    # the slow reference needs rho >= 40.2 for Theorem 2; at rho = 30 the tN design still exists
    low = example4.replace(rho=30.0, adapt=True)
    run = simulate(low, 2)
    refused = [event for event in run.adaptation.events if event.kind == "refused"]
    assert refused and all("infeasible" in event.detail["reason"] for event in refused)
    assert np.array_equal(run.adaptation.K3[:, 0, 0], np.full(2, run.design.K3[0, 0]))
    assert run.adaptation.redesigns.sum() == 0 and run.adaptation.refusals.sum() >= 2


def test_a_redesign_needs_the_rank_it_is_given():
    # after the change the reference moves along the first axis only: the fresh samples have rank 1 < 3
    example2 = load_scenario("example2")
    quiet = {**example2.disturbances, "v3": parse_signal("v3", "zero", 1)}
    scenario = example2.replace(disturbances=quiet, changes=({"time": 3.5, "Ar": -0.5 * np.eye(3), "xr": [1.0, 0, 0]},),
                                adaptation=AdaptationOptions(enabled=True, samples=6))
    run = simulate(scenario, 1)
    kinds = [event.kind for event in run.adaptation.events]
    assert kinds == ["alarm", "refused"]
    assert run.adaptation.events[1].detail["reason"] == "the fresh window has rank 1 < min_rank = 3"
    assert np.array_equal(run.adaptation.K3[0], run.design.K3)


def test_a_reference_without_noise_raises_no_alarm_while_its_model_holds():
    example2 = load_scenario("example2")
    quiet = {**example2.disturbances, "v3": parse_signal("v3", "zero", 1)}
    run = simulate(example2.replace(disturbances=quiet, adapt=True), 1)
    assert run.adaptation.alarms[0] == 0 and run.adaptation.tests[0] > 0


def test_a_monitor_on_a_reference_of_fewer_directions_than_states_tests_every_window():
    # example3's sine v3 drives its six-state reference along fewer than six directions, so every
    # calibration covariance is singular; the detector still tests (and alarms), it does not stop
    example3 = load_scenario("example3")
    monitor = example3.replace(adaptation=dataclasses.replace(example3.adaptation, enabled=True, redesign=False))
    run = simulate(monitor, 1)
    assert run.adaptation.tests[0] == 19 and run.adaptation.alarms[0] > 0
    assert np.isfinite(run.adaptation.statistic).all()


def test_every_path_is_the_same_whatever_the_chunking(adapting):
    together = simulate(adapting, 4)
    apart = [simulate(adapting, 2, first_path=first) for first in (0, 2)]
    assert np.array_equal(together.x, np.concatenate([run.x for run in apart]))
    assert np.array_equal(together.adaptation.K3, np.concatenate([run.adaptation.K3 for run in apart]))


def test_monitoring_only_counts_alarms_and_keeps_the_gains(example4):
    monitor = example4.replace(adaptation=dataclasses.replace(example4.adaptation, enabled=True, redesign=False))
    run = simulate(monitor, 2)
    assert run.adaptation.alarms.min() >= 1 and run.adaptation.redesigns.sum() == 0
    assert np.array_equal(run.adaptation.K3[:, 0, 0], np.full(2, run.design.K3[0, 0]))


def test_the_false_alarm_rate_is_the_one_asked_for():
    result = false_alarm_study(noisy_reference(load_scenario("example1")), 300)
    low, high = result["interval"]
    assert low <= result["rate"] <= high
    assert result["tests"] == 300 * 19  # (5 s − 20 calibration samples of 0.05 s) / windows of 4


def test_a_runs_interval_holds_nineteen_runs_in_twenty_of_a_correct_detector():
    # 400 runs of 300 paths whose residuals are exactly the model's (independent standard normals):
    # each run's rate falls outside null_rate_interval as often as a 95 % interval allows
    from fmu_hinf.analysis.adaptation import null_rate_interval
    options = AdaptationOptions(enabled=True).resolved(1, 21, 0.05, 0.01)
    calibration, window, tests, paths, runs = options.calibration, options.window, 19, 300, 400
    low, high = null_rate_interval(1, options, np.full(paths, tests))
    threshold = detection_threshold(1, calibration, window, options.false_alarm)
    draws = np.random.default_rng(2026).standard_normal((runs, paths, calibration + tests * window, 1))
    alarms = sum((window_statistics(draws[:, :, :calibration], draws[:, :, start:start + window]) > threshold)
                 .sum(axis=1) for start in range(calibration, calibration + tests * window, window))
    rates = alarms / (paths * tests)
    outside = int(((rates < low) | (rates > high)).sum())
    assert 8 <= outside <= 34  # binomial(400, 0.05): 20 ± 4.4; the binomial interval leaves 83 of these outside


def test_pooled_false_alarm_studies_count_every_path_and_narrow_the_interval():
    from fmu_hinf.analysis.adaptation import pooled_false_alarms
    noisy = noisy_reference(load_scenario("example1"))
    studies = [false_alarm_study(noisy.replace(seed=seed), 100) for seed in (1, 2)]
    pooled = pooled_false_alarms(noisy, studies)
    assert pooled["tests"] == sum(study["tests"] for study in studies)
    assert pooled["rate"] == sum(study["alarms"] for study in studies) / pooled["tests"]
    width = lambda interval: interval[1] - interval[0]  # noqa: E731
    assert width(pooled["interval"]) < min(width(study["interval"]) for study in studies)


@pytest.mark.slow
def test_adaptation_tracks_the_changed_reference_close_to_the_oracle_without_bumps(example4):
    result = adaptation_study(example4, 40, chunk=20)
    rms = {name: values["rms"][0] for name, values in result["methods"].items()}
    assert rms["no adaptation"] >= 2 * rms["adaptation"]
    assert rms["adaptation"] <= 1.25 * rms["oracle"]
    assert result["delay"][0]["detected"] == 1.0 and result["delay"][0]["p90"] <= 0.2
    assert result["jump_u"]["median"] < result["transient_u"]["median"]


def test_the_oracle_designs_for_the_true_new_reference(example4):
    (time, gains), = oracle_switches(example4)
    assert time == 2.5 and gains.K3[0, 0] == pytest.approx(-28.64, abs=0.01)


def test_monte_carlo_reports_the_adaptation(adapting):
    mc = run_monte_carlo(adapting, 4)
    assert mc.adaptation["paths_with_alarm"] == 1.0 and mc.adaptation["redesigns"] >= 1
    assert mc.adaptation["paths_redesigned"] == 1.0


def test_montecarlo_says_that_star_is_not_the_theorems_check_for_paths_that_redesigned(capsys):
    import json
    from fmu_hinf.app.cli import main
    assert main(["montecarlo", "example4", "--paths", "4", "--adapt", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["adaptation"]["paths_redesigned"] == 1.0
    assert summary["star_note"].startswith("100.0% of the paths re-designed: ")
    assert main(["montecarlo", "example4", "--paths", "4", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["star_note"] is None


# -- the FMUs and the master -------------------------------------------------------------------------
def test_fmus_without_changes_or_adaptation_have_none_of_their_variables():
    sizes = dimensions(load_scenario("example1"))
    names = {variable.name for variable in CONTROLLER.variables_for(sizes) + REFERENCE.variables_for(sizes)}
    assert not names & {"alarm_count", "false_alarm", "change_times", "Ar_changes"}


def test_the_native_fmus_take_changes_and_adaptation_within_what_their_detector_holds(example4, adapting):
    from fmu_hinf.fmu.native import check_supported
    check_supported(example4)
    check_supported(adapting)
    long = example4.replace(adaptation=dataclasses.replace(adapting.adaptation, calibration=300))
    with pytest.raises(InputError, match="adaptation.calibration: the native controller keeps at most 256 of them, "
                                         "got 300"):
        check_supported(long)


@pytest.fixture(scope="module")
def adapting_fmus(adapting, tmp_path_factory):
    from fmu_hinf.fmu.build import build_fmus
    return build_fmus(adapting, tmp_path_factory.mktemp("example4-adapting"))


@pytest.mark.slow
def test_the_cosimulation_equals_the_engine_with_the_redesigns_at_the_same_times(adapting, adapting_fmus):
    from fmu_hinf.cosim.master import engine_agreement, run_cosimulation
    result = run_cosimulation(adapting, adapting_fmus, fork=True)
    engine = simulate(adapting, 1)
    assert np.abs(result.trajectory.x - engine.x).max() <= 1e-10
    assert np.abs(result.trajectory.u - engine.u).max() <= 1e-10
    assert [entry["time"] for entry in result.adaptation] == pytest.approx([2.6, 2.75])
    assert result.adaptation[-1]["redesign_count"] == 1 and result.adaptation[-1]["design_time"] == pytest.approx(2.75)
    agreement = engine_agreement(adapting, result)
    assert agreement["agrees"] and agreement["max_x_difference"] <= 1e-10
    assert result.controller["K3"][0][0] == pytest.approx(engine.adaptation.K3[0, 0, 0], rel=1e-12)


@pytest.mark.slow
def test_the_adapting_controller_fmu_state_replays_bit_exactly(adapting, adapting_fmus):
    from fmu_hinf.cosim.unit import Unit
    times = adapting.grid()
    run = simulate(adapting, 1)
    save_at = int(np.searchsorted(times, 2.55 - 1e-9))  # before the alarm at 2.6 and the re-design at 2.75

    def drive(unit, start, steps):
        rows = []
        for k in range(start, start + steps):
            unit.set("x", run.x[0, k])
            unit.set("xr", run.xr[0, k])
            rows.append(np.concatenate([np.ravel(unit.get(name)) for name in (
                "u", "alarm_count", "redesign_count", "design_time", "detector_mode", "detector_statistic", "K3")]))
            unit.do_step(times[k], times[k + 1] - times[k])
        return np.array(rows)

    with Unit(adapting_fmus["controller"], "original") as unit, Unit(adapting_fmus["controller"], "copy") as copy:
        unit.initialize(adapting.t0)
        drive(unit, 0, save_at)
        state = unit.save_state()
        first = drive(unit, save_at, 40)
        unit.restore_state(state)
        replay = drive(unit, save_at, 40)
        copy.initialize(adapting.t0)
        copy.restore_state(state)
        moved = drive(copy, save_at, 40)
    assert np.array_equal(first, replay) and np.array_equal(first, moved)
    assert first[0, 2] == 0 and first[-1, 2] == 1      # the replay went across the re-design
    assert np.array_equal(first[:, 0], run.u[0, save_at:save_at + 40, 0])


def test_a_bad_change_time_in_the_reference_fmu_is_an_error(adapting, adapting_fmus):
    from fmu_hinf.core.errors import CosimulationError
    from fmu_hinf.cosim.unit import Unit
    with Unit(adapting_fmus["reference"], "bad") as unit:
        with pytest.raises(CosimulationError, match="change_times"):
            unit.initialize(adapting.t0, parameters={"change_times[1]": 0.5})


@pytest.mark.parametrize("name, value", [("false_alarm", 1.5), ("calibration", 2), ("blend", -0.1)])
def test_the_controller_fmu_refuses_a_bad_adaptation_parameter_by_name(adapting, adapting_fmus, name, value):
    from fmu_hinf.core.errors import CosimulationError
    from fmu_hinf.cosim.unit import Unit
    with Unit(adapting_fmus["controller"], "bad") as unit:
        with pytest.raises(CosimulationError, match=f"{name} = .* rejected: adaptation.{name}"):
            unit.initialize(adapting.t0, parameters={name: value})
