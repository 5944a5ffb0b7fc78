"""One FMU on the host side: load it, log into Python ``logging``, and make every FMI call through one check.

fmpy loads the binary and resolves its functions; every call after that goes
through :meth:`Unit.call` (or a function bound once by :meth:`Unit.bind` for
the master's hot loop), which raises :class:`~fmu_hinf.core.errors.CosimulationError`
with the FMU's own messages for any status worse than ``fmi2Warning``. Nothing
here imports pythonfmu: a host runs any FMU, whoever built it.
"""

from __future__ import annotations

import ctypes
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from ..core.errors import CosimulationError
from ..fmu.interface import base_name

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
WARNING = 1
_LEVELS = (logging.DEBUG, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL, logging.INFO)
_CTYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}
_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


def status_name(status: int) -> str:
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else str(status)


@dataclass(frozen=True)
class Message:
    """One message an FMU logged."""

    instance: str
    status: int
    category: str
    text: str

    @property
    def status_name(self) -> str:
        return status_name(self.status)


class Unit:
    """One instantiated FMI 2.0 co-simulation FMU.

    Parameters
    ----------
    path : path of the .fmu
    name : instance name
    logging_on : bool
        fmi2Instantiate's loggingOn (warnings and errors are logged regardless).
    logger : logging.Logger, optional
        Where messages go (default ``fmu_hinf.fmu.<name>``); every message is
        also kept in :attr:`messages`.

    Raises
    ------
    CosimulationError
        When the FMU cannot be instantiated (with what it logged).
    """

    def __init__(self, path, name: str, *, logging_on: bool = False, logger: logging.Logger | None = None):
        self.path = Path(path)
        self.name = name
        self.description = read_model_description(str(self.path))
        self.directory = extract(str(self.path))
        self.logger = logger or logging.getLogger(f"fmu_hinf.fmu.{name}")
        self.messages: list[Message] = []
        self.variables = {variable.name: variable for variable in self.description.modelVariables}
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(_libc.calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(_libc.free)
        self.fmu = FMU2Slave(guid=self.description.guid, unzipDirectory=self.directory,
                             modelIdentifier=self.description.coSimulation.modelIdentifier, instanceName=name)
        self._functions = self.fmu._functions
        try:
            self.fmu.instantiate(loggingOn=logging_on, callbacks=self._callbacks)
        except Exception:  # noqa: BLE001 - fmpy raises a bare Exception when instantiation returns NULL
            shutil.rmtree(self.directory, ignore_errors=True)
            raise CosimulationError(f"{self.path.name} could not be instantiated as {name!r}: "
                                    + self._recent(0)) from None
        self.component = self.fmu.component
        self.free = False

    def _log(self, component, instance, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        record = Message(instance.decode("utf-8", "replace") if instance else self.name, int(status),
                         category.decode("utf-8", "replace") if category else "", text)
        self.messages.append(record)
        self.logger.log(_LEVELS[record.status] if 0 <= record.status < len(_LEVELS) else logging.ERROR,
                        "[%s] %s: %s", record.status_name, record.instance, text)

    def _recent(self, first: int) -> str:
        """What the FMU logged since message ``first``, first lines first (hosts may cut long text)."""
        texts = [message.text.splitlines()[0] for message in self.messages[first:] if message.text]
        return "; ".join(texts) or "no message"

    def _check(self, function: str, status: int, first_message: int) -> int:
        if status > WARNING:
            raise CosimulationError(f"{function} of {self.name} returned {status_name(status)}: "
                                    f"{self._recent(first_message)}", status=status)
        return status

    # -- every FMI call ---------------------------------------------------------------
    def call(self, function: str, *args) -> int:
        """Call an FMI function on this instance and check its status (worse than warning raises)."""
        first = len(self.messages)
        return self._check(function, self._functions[function](self.component, *args), first)

    def bind(self, function: str):
        """``call`` for one function, resolved once (the master's hot loop)."""
        raw, component, check, messages = self._functions[function], self.component, self._check, self.messages

        def checked(*args) -> int:
            first = len(messages)
            return check(function, raw(component, *args), first)
        return checked

    # -- names ------------------------------------------------------------------------
    def refs(self, name: str) -> list[int]:
        """Value references of a variable, or of all elements of an array (``x`` → ``x[1]``, …)."""
        if name in self.variables:
            return [self.variables[name].valueReference]
        elements = [variable for key, variable in self.variables.items() if base_name(key) == name]
        if not elements:
            raise KeyError(f"{self.path.name} has no variable {name!r}")
        return [variable.valueReference for variable in elements]

    def shape(self, name: str) -> tuple:
        """The array shape of a variable from its element names (``A[2,3]`` → (2, 3))."""
        names = [key for key in self.variables if base_name(key) == name]
        if names == [name]:
            return ()
        indices = np.array([[int(i) for i in key[key.index("[") + 1:-1].split(",")] for key in names])
        return tuple(int(size) for size in indices.max(axis=0))

    def kind(self, name: str) -> str:
        """``Real``, ``Integer`` or ``Boolean``: the type of a variable (of its first element)."""
        return self.variables[name if name in self.variables else next(
            key for key in self.variables if base_name(key) == name)].type

    # -- values -----------------------------------------------------------------------
    def get(self, name: str):
        """A variable's value: a scalar, or an array of the variable's shape."""
        kind, refs = self.kind(name), self.refs(name)
        buffer = (_CTYPES[kind] * len(refs))()
        self.call(f"fmi2Get{kind}", (ctypes.c_uint * len(refs))(*refs), len(refs), buffer)
        values = np.array(buffer[:], dtype={"Real": float, "Integer": int, "Boolean": bool}[kind])
        return values.reshape(self.shape(name)) if values.size > 1 else values[0]

    def set(self, name: str, value) -> None:
        """Set a variable (all elements of an array, in the FMU's element order)."""
        kind, refs = self.kind(name), self.refs(name)
        values = np.ravel(np.asarray(value, dtype=float if kind == "Real" else int))
        if values.size != len(refs):
            raise CosimulationError(f"{self.name}.{name} has {len(refs)} elements, got {values.size} values")
        self.call(f"fmi2Set{kind}", (ctypes.c_uint * len(refs))(*refs), len(refs),
                  (_CTYPES[kind] * len(refs))(*values.tolist()))

    # -- lifecycle --------------------------------------------------------------------
    def initialize(self, start: float, stop: float | None = None, parameters: dict | None = None) -> None:
        """fmi2SetupExperiment, then the ``parameters`` set in initialization mode."""
        self.call("fmi2SetupExperiment", 0, 0.0, start, stop is not None, 0.0 if stop is None else stop)
        self.call("fmi2EnterInitializationMode")
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.call("fmi2ExitInitializationMode")

    def do_step(self, t: float, h: float) -> None:
        self.call("fmi2DoStep", t, h, 1)

    def reset(self) -> None:
        self.call("fmi2Reset")

    def close(self) -> None:
        """fmi2Terminate (its failure is only logged), fmi2FreeInstance, and remove the extracted files."""
        if self.free:
            return
        try:
            self.call("fmi2Terminate")
        except CosimulationError as error:
            self.logger.warning("%s", error)
        self._functions["fmi2FreeInstance"](self.component)
        self.fmu.freeLibrary()
        self.free = True
        shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- state ------------------------------------------------------------------------
    def save_state(self) -> bytes:
        """The FMU state, serialised (fmi2GetFMUstate + fmi2SerializeFMUstate)."""
        state = ctypes.c_void_p()
        self.call("fmi2GetFMUstate", ctypes.byref(state))
        try:
            size = ctypes.c_size_t()
            self.call("fmi2SerializedFMUstateSize", state, ctypes.byref(size))
            data = ctypes.create_string_buffer(size.value)
            self.call("fmi2SerializeFMUstate", state, data, size)
            return data.raw
        finally:
            self.call("fmi2FreeFMUstate", ctypes.byref(state))

    def restore_state(self, data: bytes) -> None:
        """Set a serialised state (fmi2DeSerializeFMUstate + fmi2SetFMUstate)."""
        state = ctypes.c_void_p()
        buffer = ctypes.create_string_buffer(data, len(data))
        self.call("fmi2DeSerializeFMUstate", buffer, len(data), ctypes.byref(state))
        try:
            self.call("fmi2SetFMUstate", state)
        finally:
            self.call("fmi2FreeFMUstate", ctypes.byref(state))
