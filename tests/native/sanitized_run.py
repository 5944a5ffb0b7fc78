"""The native FMUs and numerics under AddressSanitizer and UndefinedBehaviorSanitizer.

Run as ``LD_PRELOAD="libasan.so libubsan.so" python sanitized_run.py FOLDER``: builds Example 1's and
Example 2's native FMUs (FMI 2.0 and 3.0) with the sanitizers, runs every ordering with the fork at T1
(FMU states), resets, and the calls the standard forbids, then the designs of all three examples; any
memory error or undefined behaviour is reported on stderr by the sanitizers themselves.
"""

import os
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmu_hinf.app.scenario_files import load_scenario  # noqa: E402
from fmu_hinf.core.errors import CosimulationError  # noqa: E402
from fmu_hinf.cosim.master import Master, run_cosimulation  # noqa: E402
from fmu_hinf.cosim.unit import Unit  # noqa: E402
from fmu_hinf.fmu import native  # noqa: E402
from fmu_hinf.fmu.build import build_fmus  # noqa: E402
from fmu_hinf.fmu.platforms import host_platform  # noqa: E402

SANITIZERS = ("-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-fno-sanitize-recover=undefined", "-g")


def main(folder: Path) -> None:
    warnings.filterwarnings("ignore")
    native.COMPILER_FLAGS = native.COMPILER_FLAGS + SANITIZERS
    # the sanitizer runtimes preloaded are cc's: the FMUs are compiled by cc, for this machine alone
    os.environ["FMU_HINF_ZIG"] = ""
    for name in ("example1", "example2"):
        scenario = load_scenario(name)
        for fmi in (2, 3):
            fmus = build_fmus(scenario, folder / f"{name}-{fmi}", native=True, fmi=fmi, check=False,
                              platforms=[host_platform(fmi)])
            for ordering in ("gauss-seidel", "jacobi"):
                run_cosimulation(scenario, fmus, ordering=ordering, exogenous="fmu", fork=True)
            with Master(scenario, fmus, exogenous="fmu") as master:
                master.initialize()
                master.run(stop=50)
                master.reset()
                master.initialize()
                master.run()
            with Unit(fmus["controller"], "misuse") as unit:
                for call in (lambda: unit.do_step(0.0, 0.01), lambda: unit.set("u", np.zeros(scenario.plant.nu)),
                             lambda: unit.restore_state(b"\0" * 16)):
                    try:
                        call()
                    except CosimulationError:
                        pass
                unit.reset()  # a refused call leaves a native FMU failed until it is reset
                unit.initialize(0.0)
                for call in (lambda: unit.set("x", np.full(scenario.n, np.nan)), lambda: unit.do_step(0.0, -1.0),
                             lambda: unit.do_step(7.0, 0.01), lambda: unit.set("rho", 2.0)):
                    try:
                        call()
                    except CosimulationError:
                        pass
    from native_numerics import Numerics
    numerics = Numerics(folder / "numerics")
    for name in ("example1", "example2", "example3"):
        for estimator in ("difference", "logm"):
            for theorem3 in ("effort", "min-norm"):
                numerics.design(load_scenario(name), estimator=estimator, theorem3=theorem3)
    numerics.design(load_scenario("example1"), rho=0.8, theorem3="min-norm")
    numerics.design(load_scenario("example1"), rho=0.1)
    print("sanitized run complete")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
