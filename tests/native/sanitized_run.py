"""The native FMUs and numerics under AddressSanitizer and UndefinedBehaviorSanitizer.

Run as ``LD_PRELOAD="libasan.so libubsan.so" python sanitized_run.py FOLDER``: builds Example 1's and
Example 2's native FMUs (FMI 2.0 and 3.0) and the adapting Example 4's (FMI 2.0) with the sanitizers, runs
every ordering (example4: Jacobi) with the fork at T1 (FMU states), resets, and the calls the standard
forbids, then the designs of all three examples and of a 15-state plant (its augmented system above every
dense limit); any memory error or undefined behaviour is reported on stderr by the sanitizers themselves.
"""

import os
import sys
import warnings
from pathlib import Path

import numpy as np

# the tests (native_numerics) and the checkout they belong to, not whichever fmu_hinf is installed
sys.path[:0] = [str(Path(__file__).resolve().parents[1]), str(Path(__file__).resolve().parents[2])]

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
    # example4 with --adapt: the reference's change, the detector, a re-design and the blend, in the fork's states
    # (through FMI 2.0 and a Jacobi master only: the model is the same behind either API and in either ordering, and
    # the two others cover them)
    both = ("gauss-seidel", "jacobi")
    for scenario, versions, orderings in ((load_scenario("example1"), (2, 3), both),
                                          (load_scenario("example2"), (2, 3), both),
                                          (load_scenario("example4").replace(adapt=True), (2,), ("jacobi",))):
        name = scenario.name
        for fmi in versions:
            fmus = build_fmus(scenario, folder / f"{name}-{fmi}", native=True, fmi=fmi, check=False,
                              platforms=[host_platform(fmi)])
            for ordering in orderings:
                run_cosimulation(scenario, fmus, ordering=ordering, exogenous="fmu", fork=True)
            with Master(scenario, fmus, exogenous="fmu") as master:
                master.initialize()
                master.run(stop=50)
                master.reset()
                master.initialize()
                master.run()
                if scenario.adaptation.enabled:  # options other than the build's: the FMU simulates the threshold
                    master.reset()
                    master.initialize(parameters={"controller": {"calibration": 12}})
                    master.run(stop=int(np.searchsorted(master.times, scenario.tN)) + 2)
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
    from large_plants import large_plant_scenario
    for rho in (300.0, 12.0):  # augmented 30, above the dense limits: the open loop's fold, then a walk of gains
        numerics.design(large_plant_scenario(15, rho=rho)[0])
    print("sanitized run complete")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
