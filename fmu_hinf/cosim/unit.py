"""One FMU on the host side: load it, log into Python ``logging``, and make every FMI call through one check.

fmpy loads the binary and resolves its functions; every call after that goes
through :meth:`Unit.call` (or a function bound once by :meth:`Unit.bind` for
the master's hot loop), which raises :class:`~fmu_hinf.core.errors.CosimulationError`
with the FMU's own messages for any status worse than warning. A unit is an
FMI 2.0 or an FMI 3.0 co-simulation FMU; the methods here (values by variable
or element name, the lifecycle, FMU state, the hot-loop readers and writers)
are the same for both. Nothing here imports pythonfmu: a host runs any FMU,
whoever built it.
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
from fmpy.fmi3 import FMU3Slave

from ..core.errors import CosimulationError
from ..fmu.interface import base_name

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
WARNING = 1
_LEVELS = (logging.DEBUG, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL, logging.INFO)
_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]

# the type of a variable in the model description → the FMI function suffix, its C type, the numpy type
_TYPES = {
    2: {"Real": ("Real", ctypes.c_double, float), "Integer": ("Integer", ctypes.c_int, int),
        "Boolean": ("Boolean", ctypes.c_int, bool)},
    3: {"Float64": ("Float64", ctypes.c_double, float), "Int32": ("Int32", ctypes.c_int32, int),
        "Boolean": ("Boolean", ctypes.c_bool, bool)},
}
_BYTE = {2: ctypes.c_char, 3: ctypes.c_uint8}
_STATE_FUNCTIONS = {
    2: ("fmi2GetFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
        "fmi2SetFMUstate", "fmi2FreeFMUstate"),
    3: ("fmi3GetFMUState", "fmi3SerializedFMUStateSize", "fmi3SerializeFMUState", "fmi3DeserializeFMUState",
        "fmi3SetFMUState", "fmi3FreeFMUState"),
}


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
    """One instantiated FMI 2.0 or FMI 3.0 co-simulation FMU.

    Parameters
    ----------
    path : path of the .fmu
    name : instance name
    logging_on : bool
        The instantiation's loggingOn (warnings and errors are logged regardless).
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
        self.fmi = 3 if self.description.fmiVersion.startswith("3") else 2
        self.prefix = f"fmi{self.fmi}"
        self.directory = extract(str(self.path))
        self.logger = logger or logging.getLogger(f"fmu_hinf.fmu.{name}")
        self.messages: list[Message] = []
        self.variables = {variable.name: variable for variable in self.description.modelVariables}
        arguments = dict(guid=self.description.guid, unzipDirectory=self.directory,
                         modelIdentifier=self.description.coSimulation.modelIdentifier, instanceName=name)
        try:
            if self.fmi == 2:
                self._callbacks = fmi2CallbackFunctions()
                self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
                self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(_libc.calloc)
                self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(_libc.free)
                self.fmu = FMU2Slave(**arguments)
                self._functions = self.fmu._functions
                self.fmu.instantiate(loggingOn=logging_on, callbacks=self._callbacks)
            else:
                self.fmu = FMU3Slave(**arguments)
                self._functions = self.fmu._functions
                self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log3)
        except Exception:  # noqa: BLE001 - fmpy raises a bare Exception when instantiation returns NULL
            shutil.rmtree(self.directory, ignore_errors=True)
            raise CosimulationError(f"{self.path.name} could not be instantiated as {name!r}: "
                                    + self._recent(0)) from None
        self.component = self.fmu.component
        self.free = False
        self.initialized = False  # Terminate is allowed only after initialization

    def _log2(self, component, instance, status, category, message):
        self._log(instance.decode("utf-8", "replace") if instance else self.name, status, category, message)

    def _log3(self, environment, status, category, message):
        self._log(self.name, status, category, message)

    def _log(self, instance: str, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        record = Message(instance, int(status), category.decode("utf-8", "replace") if category else "", text)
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
    def _variable(self, name: str):
        """The model variable of a name: the variable itself, or (FMI 2.0) the first element of an array."""
        if name in self.variables:
            return self.variables[name]
        variable = next((v for key, v in self.variables.items() if base_name(key) == name), None)
        if variable is None:
            raise KeyError(f"{self.path.name} has no variable {name!r}")
        return variable

    def refs(self, name: str) -> list[int]:
        """Value references of a variable: of all elements of an array in FMI 2.0 (``x`` → ``x[1]``, …),
        the array's one in FMI 3.0."""
        if name in self.variables:
            return [self.variables[name].valueReference]
        return [variable.valueReference for key, variable in self.variables.items() if base_name(key) == name] \
            or [self._variable(name).valueReference]

    def shape(self, name: str) -> tuple:
        """The array shape of a variable (``()`` for a scalar)."""
        if self.fmi == 3:
            return tuple(int(dimension.start) for dimension in self._variable(name).dimensions)
        names = [key for key in self.variables if base_name(key) == name]
        if names == [name] or not names:
            return ()
        indices = np.array([[int(i) for i in key[key.index("[") + 1:-1].split(",")] for key in names])
        return tuple(int(size) for size in indices.max(axis=0))

    def kind(self, name: str) -> str:
        """The type of a variable as its model description names it (``Real``, ``Float64``, ``Int32``, …)."""
        return self._variable(name).type

    def _typed(self, name: str):
        return _TYPES[self.fmi][self.kind(name)]

    def _element(self, element: str) -> tuple[int, int]:
        """(value reference, flat index in the array) of one element name (``K2[1,2]``)."""
        if self.fmi == 2 or "[" not in element:
            return self._variable(element).valueReference, 0
        shape = self.shape(base_name(element))
        index = [int(i) - 1 for i in element[element.index("[") + 1:-1].split(",")]
        return self._variable(base_name(element)).valueReference, int(np.ravel_multi_index(index, shape))

    # -- values -----------------------------------------------------------------------
    def get(self, name: str):
        """A variable's value: a scalar, or an array of the variable's shape."""
        suffix, ctype, dtype = self._typed(name)
        refs, shape = self.refs(name), self.shape(name)
        size = int(np.prod(shape)) if shape else 1
        buffer = (ctype * size)()
        references = (ctypes.c_uint * len(refs))(*refs)
        if self.fmi == 2:
            self.call(f"fmi2Get{suffix}", references, len(refs), buffer)
        else:
            self.call(f"fmi3Get{suffix}", references, len(refs), buffer, size)
        values = np.array(buffer[:], dtype=dtype)
        return values.reshape(shape) if shape else values[0]

    def set(self, name: str, value) -> None:
        """Set a variable (all elements of an array, in row-major order)."""
        suffix, ctype, dtype = self._typed(name)
        refs, shape = self.refs(name), self.shape(name)
        size = int(np.prod(shape)) if shape else 1
        values = np.ravel(np.asarray(value, dtype=float if dtype is float else int))
        if values.size != size:
            raise CosimulationError(f"{self.name}.{name} has {size} elements, got {values.size} values")
        references = (ctypes.c_uint * len(refs))(*refs)
        buffer = (ctype * size)(*values.tolist())
        if self.fmi == 2:
            self.call(f"fmi2Set{suffix}", references, len(refs), buffer)
        else:
            self.call(f"fmi3Set{suffix}", references, len(refs), buffer, size)

    # -- the master's hot loop ----------------------------------------------------------
    # These functions call the FMU through untyped function pointers with every argument already a ctypes
    # object, which skips ctypes' per-argument conversions (about half the cost of a call), and check the
    # status inline; a failure raises what `call` raises.
    def _fast(self, function: str):
        raw = self._functions[function]
        return ctypes.CFUNCTYPE(ctypes.c_int)(ctypes.cast(raw, ctypes.c_void_p).value)

    def _failed(self, function: str, status: int):
        first = next((i for i in range(len(self.messages) - 1, -1, -1)
                      if self.messages[i].status <= WARNING), -1) + 1  # the messages of this failure
        self._check(function, status, first)

    def real_reader(self, elements: list[str]):
        """A function ``read(buffer)`` that fills a ctypes double array with these elements' values, in order."""
        component = ctypes.c_void_p(self.component)
        function = f"{self.prefix}Get{'Real' if self.fmi == 2 else 'Float64'}"
        get, failed = self._fast(function), self._failed
        if self.fmi == 2:
            refs = (ctypes.c_uint * len(elements))(*[self._element(e)[0] for e in elements])
            count = ctypes.c_size_t(len(elements))

            def read(buffer):
                status = get(component, refs, count, buffer)
                if status > WARNING:
                    failed(function, status)
            return read
        arrays, gather = self._arrays(elements)
        refs, count = (ctypes.c_uint * len(arrays))(*[vr for vr, _ in arrays]), ctypes.c_size_t(len(arrays))
        total = ctypes.c_size_t(sum(size for _, size in arrays))
        if np.array_equal(gather, np.arange(total.value)):  # whole arrays in order: straight into the buffer
            def read(buffer):
                status = get(component, refs, count, buffer, total)
                if status > WARNING:
                    failed(function, status)
            return read
        scratch = (ctypes.c_double * total.value)()
        values = np.ctypeslib.as_array(scratch)

        def read_elements(buffer):
            status = get(component, refs, count, scratch, total)
            if status > WARNING:
                failed(function, status)
            np.ctypeslib.as_array(buffer)[:gather.size] = values[gather]
        return read_elements

    def real_writer(self, elements: list[str]):
        """A function ``write(buffer)`` that sets these elements from a ctypes double array, in order.

        In FMI 3.0 an array is set whole, so the elements must cover every array they touch.
        """
        component = ctypes.c_void_p(self.component)
        function = f"{self.prefix}Set{'Real' if self.fmi == 2 else 'Float64'}"
        set_, failed = self._fast(function), self._failed
        if self.fmi == 2:
            refs = (ctypes.c_uint * len(elements))(*[self._element(e)[0] for e in elements])
            count = ctypes.c_size_t(len(elements))

            def write(buffer):
                status = set_(component, refs, count, buffer)
                if status > WARNING:
                    failed(function, status)
            return write
        arrays, scatter = self._arrays(elements)
        total = sum(size for _, size in arrays)
        if sorted(scatter.tolist()) != list(range(total)):
            raise CosimulationError(f"{self.name}: FMI 3.0 arrays are set whole; {elements} leave some out")
        refs, count = (ctypes.c_uint * len(arrays))(*[vr for vr, _ in arrays]), ctypes.c_size_t(len(arrays))
        scratch = (ctypes.c_double * total)()
        values, size = np.ctypeslib.as_array(scratch), ctypes.c_size_t(total)
        in_order = np.array_equal(scatter, np.arange(total))

        def write3(buffer):
            if not in_order:
                values[scatter] = np.ctypeslib.as_array(buffer)[:scatter.size]
            status = set_(component, refs, count, buffer if in_order else scratch, size)
            if status > WARNING:
                failed(function, status)
        return write3

    def _arrays(self, elements: list[str]) -> tuple[list[tuple[int, int]], np.ndarray]:
        """The arrays (value reference, size) the elements belong to, and each element's position among
        their concatenated values."""
        arrays, offsets, positions = [], {}, []
        for element in elements:
            vr, index = self._element(element)
            if vr not in offsets:
                shape = self.shape(base_name(element)) if "[" in element else ()
                offsets[vr] = sum(size for _, size in arrays)
                arrays.append((vr, int(np.prod(shape)) if shape else 1))
            positions.append(offsets[vr] + index)
        return arrays, np.array(positions, dtype=np.intp)

    def integer_reader(self, name: str):
        """A function ``read() -> int`` for one integer variable."""
        suffix, ctype, _ = self._typed(name)
        function = f"{self.prefix}Get{suffix}"
        get, failed, component = self._fast(function), self._failed, ctypes.c_void_p(self.component)
        refs, one = (ctypes.c_uint * 1)(self._variable(name).valueReference), ctypes.c_size_t(1)
        value = (ctype * 1)()
        extra = () if self.fmi == 2 else (one,)  # FMI 3.0 also passes the number of values

        def read() -> int:
            status = get(component, refs, one, value, *extra)
            if status > WARNING:
                failed(function, status)
            return value[0]
        return read

    def stepper(self):
        """A function ``step(t, h)``: one communication step."""
        function = f"{self.prefix}DoStep"
        do_step, failed, component = self._fast(function), self._failed, ctypes.c_void_p(self.component)
        double = ctypes.c_double
        if self.fmi == 2:
            no_prior_state = ctypes.c_int(1)

            def step(t, h):
                status = do_step(component, double(t), double(h), no_prior_state)
                if status > WARNING:
                    failed(function, status)
            return step
        flags = [ctypes.c_bool() for _ in range(3)]
        last = ctypes.c_double()
        pointers = [ctypes.byref(flag) for flag in flags] + [ctypes.byref(last)]
        no_prior_state = ctypes.c_bool(True)

        def step3(t, h):
            status = do_step(component, double(t), double(h), no_prior_state, *pointers)
            if status > WARNING:
                failed(function, status)
            if flags[1].value:  # terminateSimulation
                raise CosimulationError(f"{self.name} asked to terminate the simulation at t = {last.value:g}")
        return step3

    # -- lifecycle --------------------------------------------------------------------
    def enter_initialization(self, start: float, stop: float | None = None) -> None:
        """Enter initialization mode, with the experiment's start and stop time."""
        if self.fmi == 2:
            self.call("fmi2SetupExperiment", 0, 0.0, start, stop is not None, 0.0 if stop is None else stop)
            self.call("fmi2EnterInitializationMode")
        else:
            self.call("fmi3EnterInitializationMode", False, 0.0, start, stop is not None, 0.0 if stop is None else stop)
        self.initialized = True

    def initialize(self, start: float, stop: float | None = None, parameters: dict | None = None) -> None:
        """Enter initialization mode, set ``parameters``, exit it."""
        self.enter_initialization(start, stop)
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.call(f"{self.prefix}ExitInitializationMode")

    def do_step(self, t: float, h: float) -> None:
        self.stepper()(t, h)

    def reset(self) -> None:
        self.call(f"{self.prefix}Reset")
        self.initialized = False

    def close(self) -> None:
        """Terminate (its failure is only logged), free the instance, and remove the extracted files."""
        if self.free:
            return
        try:
            if self.initialized:
                self.call(f"{self.prefix}Terminate")
        except CosimulationError as error:
            self.logger.warning("%s", error)
        self._functions[f"{self.prefix}FreeInstance"](self.component)
        self.fmu.freeLibrary()
        self.free = True
        shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- state ------------------------------------------------------------------------
    @property
    def can_save_state(self) -> bool:
        """Whether the FMU says it can get, set and serialise its state (what :meth:`save_state` needs)."""
        co = self.description.coSimulation
        return bool(co.canGetAndSetFMUstate and co.canSerializeFMUstate)

    def save_state(self) -> bytes:
        """The FMU state, serialised."""
        get, size_of, serialize, _, _, free = _STATE_FUNCTIONS[self.fmi]
        state = ctypes.c_void_p()
        self.call(get, ctypes.byref(state))
        try:
            size = ctypes.c_size_t()
            self.call(size_of, state, ctypes.byref(size))
            data = (_BYTE[self.fmi] * size.value)()
            self.call(serialize, state, data, size)
            return bytes(data)
        finally:
            self.call(free, ctypes.byref(state))

    def restore_state(self, data: bytes) -> None:
        """Set a serialised state."""
        _, _, _, deserialize, set_, free = _STATE_FUNCTIONS[self.fmi]
        state = ctypes.c_void_p()
        buffer = (_BYTE[self.fmi] * len(data)).from_buffer_copy(data)
        self.call(deserialize, buffer, len(data), ctypes.byref(state))
        try:
            self.call(set_, state)
        finally:
            self.call(free, ctypes.byref(state))
