"""Load each FMU named on the command line the way a host does, in a process of its own, and say which do not.

``python loadcheck.py A.fmu B.fmu …`` extracts each FMU, loads its binary for this platform, instantiates it
as a co-simulation slave and frees it again. It prints one line per FMU that fails (its path, a tab, the
reason) and exits 1 if any does. The build runs it before it records FMUs as current: an FMU whose binary or
runtime is missing, or whose runtime cannot start, passes ``validate_fmu`` but not this.

It is run as a script, not imported: it needs fmpy only, so it starts fast, and what an FMU's runtime does to
the process (a Python-source FMU imports its own pythonfmu) stays out of the builder's.
"""

import shutil
import sys
import tempfile


def load_problem(path: str) -> str | None:
    """Why the FMU at ``path`` does not load and instantiate, or None when it does."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    from fmpy.fmi3 import FMU3Slave

    folder = tempfile.mkdtemp(prefix="fmu_hinf_loadcheck_")
    messages = []

    def log(*arguments):  # the message is the last argument of both versions' loggers
        messages.append(arguments[-1].decode("utf-8", "replace"))

    try:
        description = read_model_description(path)
        extract(path, folder)
        arguments = dict(guid=description.guid, unzipDirectory=folder, instanceName="loadcheck",
                         modelIdentifier=description.coSimulation.modelIdentifier)
        if description.fmiVersion.startswith("3"):
            slave = FMU3Slave(**arguments)
            slave.instantiate(logMessage=log)
        else:
            callbacks = fmi2CallbackFunctions()
            callbacks.logger = fmi2CallbackLoggerTYPE(log)
            callbacks.allocateMemory, callbacks.freeMemory = defaultCallbacks.allocateMemory, defaultCallbacks.freeMemory
            slave = FMU2Slave(**arguments)
            slave.instantiate(callbacks=callbacks)
        slave.freeInstance()
        return None
    except Exception as error:  # noqa: BLE001 - fmpy raises a bare Exception when instantiation fails
        reason = "; ".join(messages) or f"{type(error).__name__}: {error}"
        return reason.replace("\n", " ")[:500]
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def main(paths: list[str]) -> int:
    failed = 0
    for path in paths:
        problem = load_problem(path)
        if problem is not None:
            print(f"{path}\t{problem}", flush=True)
            failed += 1
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
