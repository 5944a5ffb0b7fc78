"""FMUs in hosts nobody here wrote: the ecos CLI (C++, no Python of its own)."""

import os
import stat
from pathlib import Path

import numpy as np
import pytest


def ecos_cli() -> Path:
    ecospy = pytest.importorskip("ecospy")
    path = Path(ecospy.__file__).parent / "binaries" / "ecos"
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


def read_ecos_csv(path: Path) -> dict:
    lines = path.read_text().splitlines()
    # ecos separates columns with ", "; the names themselves may hold commas (A[1,2])
    names = [name.strip() for name in lines[0].split(", ")]
    rows = np.array([[float(cell) for cell in line.split(", ")] for line in lines[1:]])
    return {name: rows[:, index] for index, name in enumerate(names)}


def test_the_ecos_cli_runs_a_built_fmu_without_ld_preload_and_exits_zero(built, tmp_path):
    import subprocess
    environment = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}  # no LD_PRELOAD, no PYTHONPATH
    assert "LD_PRELOAD" not in environment
    result = subprocess.run([str(ecos_cli()), "simulate", "--path", str(built["example1"]["plant"]),
                             "--stopTime", "0.2", "--stepSize", "0.01"], cwd=tmp_path, env=environment,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    data = read_ecos_csv(tmp_path / "StochasticPlant.csv")
    # no input connected: u = v = dW = 0, and Milstein is x_{k+1} = (1 + A h − ½ A1² h) x_k
    # (the correction ½ A1 g (ΔW² − h) stays); A = −2, A1 = 0.16, x0 = 3
    expected = 3.0 * (1 - 2 * 0.01 - 0.5 * 0.16 ** 2 * 0.01) ** np.arange(data["time"].size)
    assert np.allclose(data["instance::x[1][REAL]"], expected, atol=1e-6)  # the CSV prints 6 decimals
    assert data["instance::A[1,1][REAL]"][0] == -2.0
