"""A thin layer over fmpy's ``FMU2Slave``: load, log into Python ``logging``, resolve names once.

Layer 4 plumbing, shared by the master, the tools and the tests. Plain functions
and one small class in the style of fmpy itself; no framework.
"""

from __future__ import annotations

import ctypes
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from .slave import element_names

STATUS_NAMES = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")
_LEVELS = (logging.DEBUG, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL, logging.INFO)
_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


@dataclass(frozen=True)
class Message:
    """One message an FMU logged."""

    instance: str
    status: int
    category: str
    text: str

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status] if 0 <= self.status < len(STATUS_NAMES) else str(self.status)


class Unit:
    """One instantiated FMU.

    Parameters
    ----------
    path : path of the .fmu
    name : instance name
    logging_on : bool
        fmi2Instantiate's loggingOn (warnings and errors are logged regardless).
    logger : logging.Logger, optional
        Where messages go (default ``fmu_hinf.fmu.<name>``); every message is
        also kept in :attr:`messages`.
    unzip_directory : path, optional
        An already extracted copy to reuse.
    """

    def __init__(self, path, name: str, *, logging_on: bool = False, logger: logging.Logger | None = None,
                 unzip_directory=None):
        self.path = Path(path)
        self.name = name
        self.description = read_model_description(str(self.path))
        self.directory = unzip_directory or extract(str(self.path))
        self._owns_directory = unzip_directory is None
        self.logger = logger or logging.getLogger(f"fmu_hinf.fmu.{name}")
        self.messages: list[Message] = []
        self.variables = {variable.name: variable for variable in self.description.modelVariables}
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(_libc.calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(_libc.free)
        self.fmu = FMU2Slave(guid=self.description.guid, unzipDirectory=self.directory,
                             modelIdentifier=self.description.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=logging_on, callbacks=self._callbacks)
        self.free = False

    def _log(self, component, instance, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        record = Message(instance.decode("utf-8", "replace") if instance else self.name, int(status),
                         category.decode("utf-8", "replace") if category else "", text)
        self.messages.append(record)
        self.logger.log(_LEVELS[record.status] if 0 <= record.status < len(_LEVELS) else logging.ERROR,
                        "[%s] %s: %s", record.status_name, record.instance, text)

    # -- names ------------------------------------------------------------------------
    def refs(self, name: str) -> list[int]:
        """Value references of a variable, or of all elements of an array (``x`` → ``x[1]``, …)."""
        if name in self.variables:
            return [self.variables[name].valueReference]
        elements = [variable for key, variable in self.variables.items() if key.split("[")[0] == name]
        if not elements:
            raise KeyError(f"{self.path.name} has no variable {name!r}")
        return [variable.valueReference for variable in elements]

    def shape(self, name: str) -> tuple:
        """The array shape of a variable from its element names (``A[2,3]`` → (2, 3))."""
        names = [key for key in self.variables if key.split("[")[0] == name]
        if names == [name]:
            return ()
        indices = np.array([[int(i) for i in key[key.index("[") + 1:-1].split(",")] for key in names])
        return tuple(int(size) for size in indices.max(axis=0))

    # -- values -----------------------------------------------------------------------
    def get(self, name: str) -> np.ndarray:
        kind = self.variables[self.element(name)].type
        refs = self.refs(name)
        getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger, "Boolean": self.fmu.getBoolean}[kind]
        values = np.array(getter(refs))
        return values.reshape(self.shape(name)) if values.size > 1 else values[0]

    def set(self, name: str, value) -> None:
        kind = self.variables[self.element(name)].type
        values = np.ravel(np.asarray(value)).tolist()
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Boolean": self.fmu.setBoolean}[kind]
        setter(self.refs(name), values)

    def element(self, name: str) -> str:
        """The first element's FMI name (``x`` → ``x[1]``)."""
        if name in self.variables:
            return name
        return element_names(name, tuple(1 for _ in self.shape(name)))[0][0]

    # -- lifecycle --------------------------------------------------------------------
    def initialize(self, start: float, stop: float | None = None, parameters: dict | None = None) -> None:
        self.fmu.setupExperiment(startTime=start, stopTime=stop)
        self.fmu.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.fmu.exitInitializationMode()

    def close(self) -> None:
        if self.free:
            return
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()
        self.free = True
        if self._owns_directory:
            shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- state ------------------------------------------------------------------------
    def save_state(self) -> bytes:
        """The FMU state, serialised (fmi2GetFMUstate + fmi2SerializeFMUstate)."""
        state = self.fmu.getFMUstate()
        try:
            return bytes(self.fmu.serializeFMUstate(state))
        finally:
            self.fmu.freeFMUstate(state)

    def restore_state(self, data: bytes) -> None:
        """Set a serialised state (fmi2DeSerializeFMUstate + fmi2SetFMUstate)."""
        state = self.fmu.deSerializeFMUstate(data)
        try:
            self.fmu.setFMUstate(state)
        finally:
            self.fmu.freeFMUstate(state)
