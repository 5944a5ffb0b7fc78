"""Write the built-in scenarios fmu_hinf/app/scenarios/exampleK.toml from the paper's example data.

    python tools/import_paper_examples.py PATH/TO/paper   # the folder with example1.json …

The paper gives the plants, weights, ρ and the observed reference samples, but
neither T1, Tf, the communication step nor the disturbance signals. The choices
below are ours; each generated file states them in its header.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SMALL_DISTURBANCES = {
    "v1": {"kind": "sine", "amplitude": 0.2, "frequency": 0.5},
    "v2": {"kind": "square", "amplitude": 0.1, "period": 2.0},
    "v3": {"kind": "sine", "amplitude": 0.05, "frequency": 0.25},
}

CHOICES = {
    # tN is the last observation time (N·Δt); T1 = tN + 2 and Tf = tN + 5 as SPEC §8 suggests.
    "example1": {"T1": 3.0, "Tf": 6.0, "h": 0.01, "disturbances": SMALL_DISTURBANCES},
    "example2": {"T1": 3.0, "Tf": 6.0, "h": 0.01, "disturbances": SMALL_DISTURBANCES},
    "example3": {
        # torques: B1 = B2 = B3 = [0; M⁻¹] has entries ≈ 0.1, so these amplitudes are forces of order 1
        "T1": 3.5, "Tf": 6.5, "h": 0.01,
        "disturbances": {
            "v1": {"kind": "sine", "amplitude": 0.5, "frequency": 0.5},
            "v2": {"kind": "square", "amplitude": 0.2, "period": 2.0},
            "v3": {"kind": "sine", "amplitude": 0.2, "frequency": 0.25},
        },
    },
}

DESIGN = {"estimator": "difference", "method": "riccati", "theorem3": "effort"}
WHY_EFFORT = (
    "# design.theorem3 = \"effort\" (the default since docs/stages.md's study): on all three paper examples\n"
    "# the open loop (K3 = 0) already attains the scenario's ρ for Theorem 3, so the min-norm design returns\n"
    "# K3 = 0 and stage 3 would apply no control, which tracks worse than staying in stage 2. The\n"
    "# effort-weighted design (u'Ru added, ρ minimised over K3) gives a real error-feedback gain;\n"
    "# `fmu-hinf design NAME --theorem3 min-norm` shows the other.\n"
)


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (int, float)):
        return repr(value)
    if value and isinstance(value[0], list):
        return "[\n" + "".join(f"  {toml_value(row)},\n" for row in value) + "]"
    return "[" + ", ".join(toml_value(item) for item in value) + "]"


def table(name: str, entries: dict) -> str:
    lines = [f"[{name}]"]
    lines += [f"{key} = {toml_value(value)}" for key, value in entries.items()]
    return "\n".join(lines) + "\n"


def inline(entries: dict) -> str:
    return "{ " + ", ".join(f"{key} = {toml_value(value)}" for key, value in entries.items()) + " }"


def convert(source: Path) -> str:
    data = json.loads(source.read_text())
    name = data["name"]
    choice = CHOICES[name]
    observation = data["observation"]
    samples = len(observation["Xr"][0])
    tN = observation["t0"] + observation["dt"] * (samples - 1)
    header = (
        f"# {data['title']}\n"
        f"# Built from the paper's {source.name} by tools/import_paper_examples.py.\n"
        f"# Paper data: plant, weights, rho, the {samples} observed reference samples (dt = {observation['dt']}).\n"
        f"# Our choices (the paper gives none): tN = {tN:g} (the last sample), T1 = {choice['T1']}, "
        f"Tf = {choice['Tf']}, h = {choice['h']};\n"
        "# the disturbances below; the true Ar used to simulate the reference is the logm estimate of the\n"
        "# samples (exact for noise-free samples), and stage 1 replays the samples.\n"
        f"# Notes from the data: {data.get('notes', '')}\n"
        + WHY_EFFORT
    )
    parts = [header, f"name = {toml_value(name)}\ntitle = {toml_value(data['title'])}\n"
                     f"rho = {data['rho']!r}\nseed = 1\n"]
    parts.append(table("plant", data["plant"]))
    parts.append(table("reference", {"B3": data["reference"]["B3"], "Ar": "logm", "replay": True}))
    parts.append(table("weights", data["weights"]))
    parts.append(table("observation", {"t0": observation["t0"], "dt": observation["dt"], "Xr": observation["Xr"]}))
    parts.append(table("stages", {"tN": tN, "T1": choice["T1"], "Tf": choice["Tf"], "h": choice["h"]}))
    parts.append(table("simulation", {"scheme": "milstein"}))
    parts.append("[disturbances]\n" + "".join(f"{key} = {inline(spec)}\n"
                                               for key, spec in choice["disturbances"].items()))
    parts.append(table("design", DESIGN))
    if "paper_reports" in data:
        parts.append("# what the paper reports (signs restored), for the reproduction tests\n"
                     + table("paper", data["paper_reports"]))
    return "\n".join(parts)


def main(folder: str) -> None:
    target = Path(__file__).resolve().parents[1] / "fmu_hinf" / "app" / "scenarios"
    for name in CHOICES:
        (target / f"{name}.toml").write_text(convert(Path(folder) / f"{name}.json"), encoding="utf-8")
        print("wrote", target / f"{name}.toml")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "../shared/paper")
