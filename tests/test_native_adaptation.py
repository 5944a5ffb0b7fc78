"""The native FMUs beyond the paper: a reference that changes after tN (example4, example5), and the controller that
detects the change, re-learns the reference and re-designs (``--adapt``), against the Python adapting controller."""

import numpy as np
import pytest

from fmu_hinf import load_scenario
from fmu_hinf.analysis.engine import simulate
from fmu_hinf.core.errors import CosimulationError
from fmu_hinf.cosim.master import run_cosimulation
from fmu_hinf.cosim.unit import Unit
from fmu_hinf.fmu.build import build_fmus

pytestmark = pytest.mark.slow
CHANGING = ("example4", "example5")
FMI = (2, 3)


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


@pytest.mark.parametrize("fmi", FMI)
@pytest.mark.parametrize("name", CHANGING)
def test_the_native_reference_changes_where_the_engine_changes_it(native_changing, changing, name, fmi):
    # the same switch times on the grid, the same exact steps of each segment, the same jump (example5 at 3.5)
    scenario = changing[name]
    engine = simulate(scenario, 1)
    result = run_cosimulation(scenario, native_changing[name, fmi])
    assert relative(result.trajectory.xr, engine.xr) <= 1e-12


def test_a_change_out_of_order_is_refused_as_the_python_fmu_refuses_it(native_changing, changing, tmp_path):
    # one message for both variants, naming the first change out of order
    python = build_fmus(changing["example4"], tmp_path)
    messages = []
    for fmus in (python, native_changing["example4", 2]):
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
