"""fmu-hinf: hybrid, partially data-driven H∞ tracking control of linear Itô systems, as FMUs.

The controller observes a reference whose dynamics are unknown, estimates
them from the samples (Theorem 1), and tracks it with a certified
state-feedback gain (Theorem 2), then a certified error-feedback gain
(Theorem 3). This package designs those gains, simulates the closed loop
(many paths, exact moments), builds the plant, the reference, a noise source
and the controller as FMI 2.0 co-simulation FMUs, runs them with an fmpy
master, and exports them as an SSP for other tools.

A session in Python:

>>> import fmu_hinf
>>> scenario = fmu_hinf.load_scenario("example1")
>>> design = fmu_hinf.design_scenario(scenario)
>>> round(design.stage3.rho_K3, 5)      # the ρ the stage-3 gain attains
0.74029
>>> run = fmu_hinf.simulate(scenario, paths=10)
>>> run.x.shape
(10, 601, 1)

The layers, bottom to top (each imports only from those below it, which the
test suite enforces): ``core`` (validated data and shared facts),
``synthesis`` and ``fmu`` (interfaces, slave base, build), ``dynamics`` (the
plant step and the hybrid law), ``analysis`` (the closed loop and its
executors), ``cosim`` (host side), ``interop`` (SSP, checks, regression) and
``app`` (command line, scenario files, reports, sweeps).
"""

from __future__ import annotations

import importlib

__version__ = "0.2.0"

_PUBLIC = {
    "load_scenario": "app.scenario_files",
    "builtin_scenarios": "app.scenario_files",
    "Scenario": "core.scenario",
    "Plant": "core.systems",
    "DesignOptions": "core.options",
    "AdaptationOptions": "core.adaptation",
    "ReferenceChange": "core.adaptation",
    "design_scenario": "synthesis.pipeline",
    "Design": "synthesis.pipeline",
    "simulate": "analysis.engine",
    "MonteCarlo": "analysis.montecarlo",
    "Moments": "analysis.moments",
    "ClosedLoop": "analysis.closed_loop",
    "monte_carlo_summary": "analysis.comparison",
    "Trajectory": "analysis.trajectory",
    "run_monte_carlo": "analysis.montecarlo",
    "run_fork": "analysis.forks",
    "Fork": "analysis.forks",
    "exact_moments": "analysis.moments",
    "scheme_moments": "analysis.moments",
    "closed_loop": "analysis.closed_loop",
    "adaptation_study": "analysis.adaptation",
    "false_alarm_study": "analysis.adaptation",
    "build_fmus": "fmu.build",
    "BuiltFmus": "fmu.interface",
    "run_cosimulation": "cosim.master",
    "Cosimulation": "cosim.master",
    "export_ssp": "interop.ssp",
    "FmuHinfError": "core.errors",
    "InputError": "core.errors",
    "InfeasibleRho": "core.errors",
    "NumericalError": "core.errors",
    "CertificateError": "core.errors",
    "BuildError": "core.errors",
    "CosimulationError": "core.errors",
    "EstimationWarning": "core.errors",
    "SamplingWarning": "core.errors",
}
"""Public name → the module (below this package) that defines it."""

__all__ = sorted(_PUBLIC) + ["__version__"]


def __getattr__(name: str):
    # names load on first use: an FMU imports a few modules of this package, never the whole API
    if name in _PUBLIC:
        value = getattr(importlib.import_module(f"{__name__}.{_PUBLIC[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
