"""Print an FMU's interface (inputs, outputs, parameters) as a Markdown table, from its modelDescription.

    python tools/interface_table.py fmu-build/example1/HybridHinfController.fmu [--all]

Array elements are folded into one row (``x[1..n]``); ``--all`` lists parameters too.
"""

from __future__ import annotations

import argparse
import re

from fmpy import read_model_description


def rows(path: str, include_parameters: bool):
    description = read_model_description(path)
    seen = {}
    for variable in description.modelVariables:
        if variable.causality == "parameter" and not include_parameters:
            continue
        base = variable.name.split("[")[0]
        text = re.sub(r" \((component \d+|row \d+, column \d+)\)$", "", variable.description or "")
        entry = seen.setdefault((variable.causality, base), {"names": [], "type": variable.type,
                                                             "description": text})
        entry["names"].append(variable.name)
    for (causality, base), entry in seen.items():
        names = entry["names"]
        label = base if names == [base] else f"{base}[…] ({len(names)})"
        yield causality, label, entry["type"], entry["description"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fmu")
    parser.add_argument("--all", action="store_true", help="include parameters")
    args = parser.parse_args()
    print("| causality | variable | type | description |")
    print("|---|---|---|---|")
    order = {"input": 0, "output": 1, "parameter": 2}
    for causality, label, kind, text in sorted(rows(args.fmu, args.all), key=lambda row: order.get(row[0], 3)):
        print(f"| {causality} | `{label}` | {kind} | {text} |")


if __name__ == "__main__":
    main()
