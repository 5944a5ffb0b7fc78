"""`fmu-hinf design`: the table, the JSON object, and errors as one line."""

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import EXAMPLES
from fmu_hinf.app.cli import main
from fmu_hinf.core.systems import AugmentedSystem

REQUIRED_KEYS = {"Ar_hat", "inv_XrXrT_N", "inv_XrXrT_N1", "rank", "rho", "rho_min", "P2", "K2", "P3", "K3",
                 "cert2_max_eig", "cert3_max_eig"}


@pytest.mark.parametrize("name", EXAMPLES)
def test_design_json_has_the_keys_and_certificates_that_hold_when_recomputed(name, capsys, scenarios):
    assert main(["design", name, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert REQUIRED_KEYS <= set(data)
    assert data["certificate2"]["passed"] and data["certificate3"]["passed"]
    assert data["rho_min"] < data["rho"]
    n = len(data["Ar_hat"])
    assert len(data["P2"]) == 2 * n and len(data["K3"][0]) == n
    # the printed matrices themselves satisfy the inequalities, checked here from scratch
    scenario = scenarios[name]
    system = AugmentedSystem(scenario.plant, data["Ar_hat"], scenario.B3, scenario.Q, scenario.R)
    H1 = system.theorem2().residual(np.array(data["P2"]), data["rho"])
    effort = data["theorem3"]["objective"] == "effort"
    H2 = system.theorem3(np.array(data["K3"]), effort=effort).residual(np.array(data["P3"]), data["rho"])
    assert np.linalg.eigvalsh(H1).max() == pytest.approx(data["cert2_max_eig"], rel=1e-6, abs=1e-12) and \
        np.linalg.eigvalsh(H1).max() < 0
    assert np.linalg.eigvalsh(H2).max() < 0
    assert np.allclose(data["K2"], -np.linalg.solve(scenario.R, system.B.T @ np.array(data["P2"])), rtol=1e-10)


def test_design_table_names_the_parts(capsys):
    assert main(["design", "example1", "--theorem3", "min-norm"]) == 0
    out = capsys.readouterr().out
    for text in ("Âr", "rank(Xr Xr')", "smallest feasible ρ = 0.740278", "K2 =", "K3 =", "H1:", "H2:", "[pass]"):
        assert text in out
    assert "already attains" in out


def test_design_with_the_lmi_route_and_logm(capsys):
    assert main(["design", "example1", "--method", "lmi", "--estimator", "logm", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["estimator"] == "logm" and data["method"] == "lmi"
    assert abs(data["Ar_hat"][0][0] + 1.5789) < 1e-4


def test_bad_input_is_one_line_on_stderr_with_status_2(capsys):
    assert main(["design", "example1", "--rho", "0.5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rho:" in err and "the smallest ρ both stages meet is 0.740291" in err
    assert "Traceback" not in err


def test_console_script_runs_as_a_subprocess():
    result = subprocess.run([sys.executable, "-m", "fmu_hinf", "design", "example2", "--json"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["certificate3"]["passed"]
