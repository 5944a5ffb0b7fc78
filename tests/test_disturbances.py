"""Disturbance signals: each kind evaluates as specified; noise is seeded per path."""

import numpy as np
import pytest

from fmu_hinf.app.scenario_files import load_scenario, scenario_from_dict, scenario_to_dict
from fmu_hinf.core.errors import InputError
from fmu_hinf.core.signals import SignalStream, parse_signal

TIMES = np.linspace(0.0, 2.0, 201)


def test_zero_and_constant():
    assert np.all(parse_signal("v1", "zero", 2).values(TIMES) == 0)
    values = parse_signal("v1", {"kind": "constant", "value": [1.0, -2.0]}, 2).values(TIMES)
    assert values.shape == (201, 2) and np.all(values == [1.0, -2.0])


def test_sine():
    signal = parse_signal("v1", {"kind": "sine", "amplitude": 2.0, "frequency": 0.5, "phase": 0.1, "offset": 1.0}, 1)
    assert np.allclose(signal.values(TIMES)[:, 0], 1.0 + 2.0 * np.sin(np.pi * TIMES + 0.1))


def test_step_switches_at_its_time():
    values = parse_signal("v2", {"kind": "step", "amplitude": 3.0, "time": 1.0, "initial": -1.0}, 1).values(TIMES)
    assert np.all(values[TIMES < 1.0] == -1.0) and np.all(values[TIMES >= 1.0] == 3.0)


def test_square_has_its_duty_cycle():
    fine = np.linspace(0.0, 2.0, 200_001)[:-1]
    values = parse_signal("v3", {"kind": "square", "amplitude": 1.0, "period": 0.5, "duty": 0.25}, 1).values(fine)
    assert np.mean(values > 0) == pytest.approx(0.25, abs=1e-4)
    assert set(np.unique(values)) == {-1.0, 1.0}


def scenario_with_v3_table(tmp_path, table: str):
    """Example 2 with B3 = I (three reference disturbances) and v3 read from a CSV file beside its scenario file."""
    (tmp_path / "v.csv").write_text(table)
    data = scenario_to_dict(load_scenario("example2"))
    data["reference"]["B3"] = np.eye(3).tolist()
    data["disturbances"]["v3"] = {"kind": "table", "file": "v.csv"}
    return scenario_from_dict(data, source=tmp_path / "scenario.toml")


def test_table_from_csv_beside_the_scenario_file_interpolates_linearly(tmp_path):
    scenario = scenario_with_v3_table(tmp_path, "time,a,b,c\n0,0,10,1\n1,2,10,1\n2,2,0,1\n")
    values = scenario.disturbances["v3"].values(np.array([0.5, 1.5, 3.0]))
    assert np.allclose(values, [[1.0, 10.0, 1.0], [2.0, 5.0, 1.0], [2.0, 0.0, 1.0]])


def test_table_with_the_wrong_number_of_columns_is_named(tmp_path):
    with pytest.raises(InputError) as info:
        scenario_with_v3_table(tmp_path, "0,1\n1,2\n")
    assert info.value.field == "disturbances.v3.values"


def test_an_unreadable_table_file_is_named(tmp_path):
    data = scenario_to_dict(load_scenario("example2"))
    data["disturbances"]["v3"] = {"kind": "table", "file": "missing.csv"}
    with pytest.raises(InputError, match="cannot read table") as info:
        scenario_from_dict(data, source=tmp_path / "scenario.toml")
    assert info.value.field == "disturbances.v3.file"


def test_band_limited_noise_is_seeded_per_path_and_has_its_intensity():
    signal = parse_signal("v1", {"kind": "noise", "intensity": 0.5, "bandwidth": 5.0}, 1)
    times = np.linspace(0, 200, 20001)
    a = signal.values(times, seed=1, path=3)
    assert np.array_equal(a, signal.values(times, seed=1, path=3))
    assert not np.array_equal(a, signal.values(times, seed=1, path=4))
    assert a.std() == pytest.approx(0.5, rel=0.05)
    # the correlation time is 1/(2π·bandwidth): samples 0.3 s apart are nearly independent
    assert abs(np.corrcoef(a[:-30, 0], a[30:, 0])[0, 1]) < 0.1


def test_many_paths_of_noise_at_once_are_the_numbers_each_paths_stream_gives():
    # the engine draws all paths together, the FMUs and the master one time at a time: same numbers, bit for bit
    signal = parse_signal("v3", {"kind": "noise", "intensity": [0.05, 0.2], "bandwidth": [50.0, 1.0]}, 2)
    times = np.concatenate([np.linspace(0.0, 1.0, 101), [1.004, 1.5]])  # uneven steps too
    together = signal.noise(times, seed=9, first_path=5, paths=3)
    assert together.shape == (3, times.size, 2)
    for k in range(3):
        stream = SignalStream(signal, seed=9, path=5 + k)
        assert np.array_equal(together[k], [stream.value(t) for t in times])
    with pytest.raises(InputError, match="not noise"):
        parse_signal("v3", {"kind": "sine", "amplitude": 1.0, "frequency": 1.0}, 1).noise(times)


def test_worst_case_has_no_open_loop_values():
    signal = parse_signal("v1", "worst-case", 2)
    assert signal.is_feedback and np.all(signal.values(TIMES) == 0)


def test_unknown_parameter_is_named():
    with pytest.raises(InputError) as info:
        parse_signal("v2", {"kind": "sine", "amplitude": 1, "frequency": 1, "speed": 2}, 1)
    assert info.value.field == "disturbances.v2.speed"
