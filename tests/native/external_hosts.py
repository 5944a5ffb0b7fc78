"""Run an SSP in two C++ co-simulation engines and print what they computed, at full precision, as JSON.

Run with an empty environment (``env -i python -I external_hosts.py SSP STEPS STEP``): neither engine nor
the FMUs may rely on a Python variable. Prints ``{"ecos": {...}, "libcosim": {...}}`` with the plant's x and
the reference's xr at every communication point.
"""

import json
import sys


def ecos_rows(ssp: str, steps: int, step: float, n: int) -> dict:
    from ecospy import EcosSimulation
    x, xr = [], []
    with EcosSimulation(step_size=step, ssp_path=ssp) as simulation:
        simulation.init()
        for k in range(steps + 1):
            if k:
                simulation.step(1)
            x.append([simulation.get_real(f"plant::x[{i}]") for i in range(1, n + 1)])
            xr.append([simulation.get_real(f"reference::xr[{i}]") for i in range(1, n + 1)])
        simulation.terminate()
    return {"x": x, "xr": xr}


def libcosim_rows(ssp: str, steps: int, step: float, n: int) -> dict:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(ssp, step_size=int(round(step * 1e9)))  # nanoseconds
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    rows = {}
    for instance, signal in (("plant", "x"), ("reference", "xr")):
        index = execution.slave_index_from_instance_name(instance)
        names = {(v.name.decode() if isinstance(v.name, bytes) else v.name): v.reference
                 for v in execution.slave_variables(index)}
        rows[signal] = (index, [names[f"{signal}[{i}]"] for i in range(1, n + 1)])
    out = {"x": [], "xr": []}
    for _ in range(steps):
        execution.step(1)
        for signal, (index, references) in rows.items():
            out[signal].append(list(observer.last_real_values(index, references)))
    return out


if __name__ == "__main__":
    path, steps, step, n = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
    print(json.dumps({"ecos": ecos_rows(path, steps, step, n), "libcosim": libcosim_rows(path, steps, step, n)}))
