"""Native FMUs: FMI 2.0 and FMI 3.0 co-simulation FMUs in C, with no Python where they run.

Each FMU is one model file (``fmus/<Model>/model.c`` and its ``model.h``), the FMI plumbing every unit
shares (``fmus/fmi/``: the two APIs and the instance's state machine), the numerics library it needs
(``fmus/numerics/``: no FMI types, callable on its own), and three files generated here from the FMU's interface table and the
scenario: ``config.h`` (dimensions, variable offsets), ``variables.c`` (the variable table and the
start values) and, for the ExogenousSource, ``resources.c`` (the disturbance signals). The FMU carries
all of them under ``sources/`` (with ``buildDescription.xml`` for FMI 3.0) so that any tool can compile it
for its own platform, and the binary compiled here (C99, ``-O2``, warnings as errors, libc and libm only).

FMI 2.0 variables are scalar (``x[1]``, ``A[1,2]``), as in the Python-source FMUs; FMI 3.0 variables are
arrays with their dimensions.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from ..core import messages, settings
from ..core.adaptation import DETECTOR_MODES
from ..core.errors import BuildError, InputError
from ..core.options import CHOICES
from .archive import generation_time, write_archive
from .bundle import digest, fmus_source_folder
from .interface import (ADAPTATION_FIELDS, INTERFACES, Interface, Variable, dimensions, element_names,
                        unit_definitions)

FMI_VERSIONS = (2, 3)
NUMERICS_SOURCES = {
    "plant": (),
    "reference": ("linalg.c", "timegrid.c"),
    "exogenous": ("timegrid.c", "streams.c", "signals.c"),
    # the change detector simulates its threshold from the streams when a host changes the options it depends on
    "controller": ("linalg.c", "riccati.c", "synthesis.c", "timegrid.c", "streams.c", "detector.c"),
}
"""The C sources of ``fmus/numerics`` each model needs."""
NUMERICS_HEADERS = ("linalg.h", "riccati.h", "synthesis.h", "timegrid.h", "streams.h", "signals.h", "detector.h")
PLUMBING_SOURCES = {2: ("fmi2.c", "instance.c"), 3: ("fmi3.c", "instance.c")}
"""The C sources of ``fmus/fmi`` an FMU of each FMI version compiles."""
PLUMBING_HEADERS = ("instance.h",)
FMI_HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
               3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}
PLATFORM_FOLDER = {2: "linux64", 3: "x86_64-linux"}
COMPILER_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-fPIC", "-shared",
                  "-fvisibility=hidden")
C_TYPES = {"Real": ("REAL", "R"), "Integer": ("INTEGER", "I"), "Boolean": ("BOOLEAN", "B")}
TYPE_ENUM = {"Real": "TYPE_REAL", "Integer": "TYPE_INTEGER", "Boolean": "TYPE_BOOLEAN"}
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
LOG_CATEGORIES = (("logStatusWarning", "Log messages with status Warning."),
                  ("logStatusDiscard", "Log messages with status Discard."),
                  ("logStatusError", "Log messages with status Error."), ("logAll", "Log all messages."))


def plumbing_folder() -> Path:
    """``fmus/fmi``: the FMI 2.0 and 3.0 APIs and the instance every native FMU shares."""
    return fmus_source_folder() / "fmi"


def numerics_folder() -> Path:
    """``fmus/numerics``: the C twin of the package's numerics, a library with no FMI in it."""
    return fmus_source_folder() / "numerics"


def shared_sources(role: str, fmi: int) -> list[Path]:
    """The files of ``fmus/fmi`` and ``fmus/numerics`` one native FMU carries (sources and headers)."""
    plumbing = [plumbing_folder() / name for name in (*PLUMBING_SOURCES[fmi], *PLUMBING_HEADERS)]
    return plumbing + [numerics_folder() / name for name in (*NUMERICS_SOURCES[role], *NUMERICS_HEADERS)]


def fmi_headers_folder() -> Path:
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


@dataclass(frozen=True)
class Slot:
    """Where one variable lives: its index, its storage offset, its element count, its value references."""

    variable: Variable
    index: int
    offset: int
    count: int
    shape: tuple
    first_vr: int  # FMI 2.0: the first element's value reference
    vr: int        # FMI 3.0: the variable's value reference


def layout(interface: Interface, sizes: dict) -> list[Slot]:
    """The storage of the variables of an interface for given dimensions (typed offsets, value references)."""
    offsets = {kind: 0 for kind in C_TYPES}
    slots, vr = [], 0
    for index, variable in enumerate(interface.variables_for(sizes)):
        shape = variable.dimensions(sizes)
        count = int(np.prod(shape)) if shape else 1
        slots.append(Slot(variable, index, offsets[variable.type], count, shape, vr, index + 1))
        offsets[variable.type] += count
        vr += count
    return slots


def _c_double(value: float) -> str:
    return repr(float(value)) if np.isfinite(value) else "0.0"


def adaptation_constants(scenario) -> list[str]:
    """What an adapting controller's config.h adds: the scenario field each adaptation parameter carries (its refusals
    name it), and the detection threshold of the options the FMU is built with, computed here as the Python
    controller computes it. The FMU uses that threshold while a host leaves false_alarm, detection_window and
    calibration at these values, and simulates its own (the same numbers, from the same stream) when it changes one
    of them: the threshold always follows the options."""
    options = scenario.adapting
    lines = [f'#define FIELD_{name} "adaptation.{field}"' for name, field in ADAPTATION_FIELDS.items()]
    return lines + ["", f"#define BUILT_THRESHOLD {options.threshold(scenario.n)!r}",
                    f"#define BUILT_FALSE_ALARM {options.false_alarm!r}",
                    f"#define BUILT_CALIBRATION {options.calibration}", f"#define BUILT_WINDOW {options.window}", ""]


def config_header(interface: Interface, sizes: dict, slots: list[Slot], token: str, extra=()) -> str:
    """config.h: the dimensions, each variable's place, and what else the model needs from the build (``extra``
    lines)."""
    counts = {kind: sum(slot.count for slot in slots if slot.variable.type == kind) for kind in C_TYPES}
    lines = [f"/* generated by fmu_hinf.fmu.native from the interface of {interface.model_identifier}; do not edit */",
             "#ifndef CONFIG_H", "#define CONFIG_H", "",
             f'#define MODEL_IDENTIFIER_TEXT "{interface.model_identifier}"',
             f'#define INSTANTIATION_TOKEN "{token}"', ""]
    lines += [f"#define DIM_{name} {size}" for name, size in sizes.items()]
    lines += ["", f"#define NUMBER_OF_VARIABLES {len(slots)}"]
    lines += [f"#define NUMBER_OF_{kind.upper()}S {max(1, count)} /* {count} in use */" for kind, count in counts.items()]
    lines.append("")
    for slot in slots:
        prefix = C_TYPES[slot.variable.type][1]
        lines.append(f"#define V_{slot.variable.name} {slot.index}")
        lines.append(f"#define {prefix}_{slot.variable.name} {slot.offset}")
    lines += ["", *extra, "#endif", ""]
    return "\n".join(lines)


def _c_string(text: str) -> str:
    """A C string literal of UTF-8 text."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def bounds_source(slots: list[Slot]) -> str:
    """``variables_check``: every bound of the interface table (:class:`~fmu_hinf.fmu.interface.Bound`), refusing a
    value with the message the Python-source FMUs give (:meth:`Bound.refusal`)."""
    by_name = {slot.variable.name: slot for slot in slots}
    bounded = [slot for slot in slots if slot.variable.bound is not None]
    lines = ["/* the bounds of the interface table; a value outside one is refused with its message */",
             "Status variables_check(Instance *instance, int variable, double value) {"]
    if not bounded:
        return "\n".join(lines + ["    (void)instance, (void)variable, (void)value;", "    return STATUS_OK;", "}"]) + "\n"
    lines += ["    double limit;", "    switch (variable) {"]
    for slot in bounded:
        bound, name = slot.variable.bound, slot.variable.name
        if isinstance(bound.limit, str):
            source = by_name[bound.limit]
            limit = f"instance->s.real[{C_TYPES[source.variable.type][1]}_{source.variable.name} + {source.count - 1}]"
        else:
            limit = _c_double(bound.limit)
        head, marked, tail = bound.reason.partition("{limit}")
        text = f"{name} = %g rejected: " + head.replace("%", "%%") + ("%g" + tail.replace("%", "%%") if marked else "")
        lines += [f"    case V_{name}:", f"        limit = {limit};",
                  f"        if (!(value {'>' if bound.strict else '>='} limit)) {{",
                  f"            return instance_fail(instance, {_c_string(text)}, value{', limit' if marked else ''});",
                  "        }", "        break;"]
    lines += ["    default:", "        break;", "    }", "    return STATUS_OK;", "}"]
    return "\n".join(lines) + "\n"


def variables_source(slots: list[Slot], starts: dict) -> str:
    lines = ['/* generated by fmu_hinf.fmu.native from the interface table; do not edit */', '#include "instance.h"', "",
             "const VariableInfo VARIABLES[NUMBER_OF_VARIABLES] = {"]
    for slot in slots:
        v = slot.variable
        choice = CHOICES[v.option] if v.option else None
        options, legend = (len(choice.values), _c_string(choice.legend())) if choice else (0, "NULL")
        dims = ", ".join(str(size) for size in (*slot.shape, 0, 0, 0)[:3])
        lines.append(f'    {{"{v.name}", {TYPE_ENUM[v.type]}, CAUSALITY_{v.causality.upper()}, '
                     f'VARIABILITY_{v.fmi_variability.upper()}, {slot.offset}, {slot.count}, {options}, {legend}, '
                     f'{len(slot.shape)}, {{{dims}}}}},')
    lines += ["};", "", "const int FIRST_VR[NUMBER_OF_VARIABLES] = {" + ", ".join(str(s.first_vr) for s in slots) + "};"]
    for kind, (name, _) in C_TYPES.items():
        values = [value for slot in slots if slot.variable.type == kind
                  for value in np.ravel(starts[slot.variable.name]).tolist()]
        text = ", ".join(_c_double(value) if kind == "Real" else str(int(value)) for value in values) or "0"
        c_type = "double" if kind == "Real" else "int"
        lines.append(f"const {c_type} {name}_START[NUMBER_OF_{kind.upper()}S] = {{{text}}};")
    return "\n".join(lines) + "\n\n" + bounds_source(slots)


_SIGNAL_KINDS = {"zero": "SIGNAL_ZERO", "constant": "SIGNAL_CONSTANT", "sine": "SIGNAL_SINE", "step": "SIGNAL_STEP",
                 "square": "SIGNAL_SQUARE", "noise": "SIGNAL_NOISE", "table": "SIGNAL_TABLE",
                 "worst-case": "SIGNAL_WORST_CASE"}
_SIGNAL_FIELDS = {"constant": {"a": "value"}, "sine": {"a": "amplitude", "b": "frequency", "c": "phase", "d": "offset"},
                  "step": {"a": "amplitude", "c": "initial"}, "square": {"a": "amplitude", "b": "period", "d": "offset"},
                  "noise": {"a": "intensity", "b": "bandwidth"}}
_SIGNAL_SCALARS = {"step": "time", "square": "duty"}


def resources_source(scenario) -> str:
    """The scenario's disturbance signals as C data for the ExogenousSource."""
    from ..core.signals import SIGNALS
    from ..core.streams import DISTURBANCE
    arrays, specs = [], []
    for name in SIGNALS:
        signal = scenario.disturbances[name]
        fields = {field: "NULL" for field in "abcd"}
        for field, key in _SIGNAL_FIELDS.get(signal.kind, {}).items():
            values = np.broadcast_to(signal.params[key], (signal.size,))
            arrays.append(f"static const double {name}_{field}[] = {{{', '.join(_c_double(v) for v in values)}}};")
            fields[field] = f"{name}_{field}"
        scalar = float(signal.params[_SIGNAL_SCALARS[signal.kind]]) if signal.kind in _SIGNAL_SCALARS else 0.0
        times, values, points = "NULL", "NULL", 0
        if signal.kind == "table":
            points = signal.params["times"].size
            arrays.append(f"static const double {name}_times[] = {{{', '.join(map(_c_double, signal.params['times']))}}};")
            arrays.append(f"static const double {name}_values[] = "
                          f"{{{', '.join(map(_c_double, np.ravel(signal.params['values'])))}}};")
            times, values = f"{name}_times", f"{name}_values"
        specs.append(f"    {{{_SIGNAL_KINDS[signal.kind]}, {signal.size}, {DISTURBANCE[name]}, {points}, "
                     f"{fields['a']}, {fields['b']}, {fields['c']}, {fields['d']}, {_c_double(scalar)}, {times}, "
                     f"{values}}},")
    return "\n".join(["/* generated by fmu_hinf.fmu.native from the scenario's disturbances; do not edit */",
                      '#include <stddef.h>', '#include "signals.h"', "", *arrays, "", "const SignalSpec SIGNAL_SPECS[3] = {", *specs, "};", ""])


def options_header() -> str:
    """options.h: the FMI code of every option value (``THEOREM3_EFFORT``), from the option tables, and of every mode
    of the change detector (``DETECTOR_MONITORING``), from :data:`~fmu_hinf.core.adaptation.DETECTOR_MODES`."""
    lines = ["/* generated by fmu_hinf.fmu.native from fmu_hinf.core.options and .adaptation; do not edit */",
             "#ifndef OPTIONS_H", "#define OPTIONS_H", ""]
    for choice in CHOICES.values():
        lines += [f"#define {choice.name.upper()}_{value.upper().replace('-', '_')} {choice.code(value)}"
                  for value in choice.values]
    # the change detector's modes (an adapting controller's detector_mode output)
    lines += [f"#define DETECTOR_{mode.upper().replace('-', '_').replace(' ', '_')} {code}"
              for code, mode in DETECTOR_MODES.items()]
    return "\n".join(lines + ["", "#endif", ""])


def generated_headers() -> dict[str, str]:
    """The headers every native FMU and the numerics library include, generated from the package's tables:
    ``options.h`` (option codes), ``settings.h`` (numerical settings) and ``messages.h`` (shared messages)."""
    return {"options.h": options_header(), "settings.h": settings.c_header(), "messages.h": messages.c_header()}


def ziggurat_header() -> str:
    """NumPy's ziggurat tables (as numba ships them for its Generator support), for the ExogenousSource."""
    from ..core.vector_width import use_widest_vectors
    use_widest_vectors()  # the first import of numba in a process fixes its code generation
    from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r
    doubles = lambda values: ", ".join(float(value).hex() for value in values)  # noqa: E731 - exact, C99 hex floats
    return "\n".join([
        "/* NumPy's ziggurat tables for standard_normal (numpy/random/src/distributions/ziggurat_constants.h) */",
        "#ifndef ZIGGURAT_H", "#define ZIGGURAT_H", "#include <stdint.h>",
        f"static const double ZIGGURAT_R = {float(ziggurat_nor_r).hex()};",
        f"static const double ZIGGURAT_INV_R = {float(ziggurat_nor_inv_r).hex()};",
        f"static const double ZIGGURAT_WI[256] = {{{doubles(wi_double)}}};",
        f"static const double ZIGGURAT_FI[256] = {{{doubles(fi_double)}}};",
        "static const uint64_t ZIGGURAT_KI[256] = {"
        + ", ".join(f"UINT64_C(0x{int(value):x})" for value in np.asarray(ki_double, dtype=np.uint64)) + "};",
        "#endif", ""])


def _start_text(variable: Variable, values) -> str:
    values = np.ravel(values).tolist()
    if variable.type == "Real":
        return " ".join(repr(float(value)) for value in values)
    if variable.type == "Boolean":
        return " ".join("true" if value else "false" for value in values)
    return " ".join(str(int(value)) for value in values)


def _header(root: ET.Element, scenario, units: dict, fmi: int) -> None:
    # FMI 3.0 declares the independent variable time (in s) explicitly
    declared = set(units.values()) | ({"s"} if fmi == 3 else set())
    if declared:
        root.append(unit_definitions(declared))
    categories = ET.SubElement(root, "LogCategories")
    for name, description in LOG_CATEGORIES:
        ET.SubElement(categories, "Category", name=name, description=description)
    ET.SubElement(root, "DefaultExperiment", startTime=repr(scenario.t0), stopTime=repr(scenario.Tf),
                  stepSize=repr(scenario.h))


def _attributes(variable: Variable) -> dict:
    attributes = {"causality": variable.causality, "variability": variable.fmi_variability}
    if variable.causality == "output":
        attributes["initial"] = "exact"
    return attributes


def model_description(interface: Interface, scenario, slots: list[Slot], starts: dict, token: str, fmi: int,
                      description: str, sources: list[str]) -> bytes:
    """modelDescription.xml of a native FMU, FMI 2.0 (scalar variables, each with its component's unit) or FMI 3.0
    (arrays: one unit per array, given where its elements share it)."""
    units = interface.element_units(scenario) if fmi == 2 else interface.units(scenario)
    common = {"modelName": interface.model_identifier, "description": description,
              "generationTool": "fmu-hinf (native)",
              "generationDateAndTime": generation_time(),
              "variableNamingConvention": "structured"}
    if fmi == 2:
        root = ET.Element("fmiModelDescription", fmiVersion="2.0", guid=token, numberOfEventIndicators="0", **common)
        cosim = ET.SubElement(root, "CoSimulation", modelIdentifier=interface.model_identifier,
                              needsExecutionTool="false", canHandleVariableCommunicationStepSize="true",
                              canInterpolateInputs="false", maxOutputDerivativeOrder="0",
                              canRunAsynchronuously="false", canBeInstantiatedOnlyOncePerProcess="false",
                              canNotUseMemoryManagementFunctions="true", canGetAndSetFMUstate="true",
                              canSerializeFMUstate="true", providesDirectionalDerivative="false")
        files = ET.SubElement(cosim, "SourceFiles")
        for name in sources:
            ET.SubElement(files, "File", name=name)
        _header(root, scenario, units, fmi)
        variables = ET.SubElement(root, "ModelVariables")
        positions = {}
        for slot in slots:
            v = slot.variable
            for (name, index), value in zip(element_names(v.name, slot.shape), np.ravel(starts[v.name])):
                element = ET.SubElement(variables, "ScalarVariable", name=name,
                                        valueReference=str(slot.first_vr + len(positions.setdefault(v.name, []))),
                                        description=v.element_description(index), **_attributes(v))
                positions[v.name].append(len(variables))
                typed = ET.SubElement(element, v.type, start=_start_text(v, value))
                if name in units:
                    typed.set("unit", units[name])
        structure = ET.SubElement(root, "ModelStructure")
        outputs = ET.SubElement(structure, "Outputs")
        for slot in slots:
            v = slot.variable
            if v.causality != "output":
                continue
            inputs = [str(position) for source in v.depends_on for position in positions[source]]
            for position in positions[v.name]:
                attributes = {"index": str(position), "dependencies": " ".join(inputs)}
                if inputs:
                    attributes["dependenciesKind"] = " ".join("dependent" for _ in inputs)
                ET.SubElement(outputs, "Unknown", **attributes)
    else:
        root = ET.Element("fmiModelDescription", fmiVersion="3.0", instantiationToken=token, **common)
        ET.SubElement(root, "CoSimulation", modelIdentifier=interface.model_identifier,
                      canHandleVariableCommunicationStepSize="true", canGetAndSetFMUState="true",
                      canSerializeFMUState="true", providesDirectionalDerivative="false",
                      providesAdjointDerivatives="false", canBeInstantiatedOnlyOncePerProcess="false",
                      hasEventMode="false")
        _header(root, scenario, units, fmi)
        variables = ET.SubElement(root, "ModelVariables")
        ET.SubElement(variables, "Float64", name="time", valueReference="0", causality="independent",
                      variability="continuous", description="simulation time", unit="s")
        for slot in slots:
            v = slot.variable
            element = ET.SubElement(variables, FMI3_TYPES[v.type], name=v.name, valueReference=str(slot.vr),
                                    description=v.full_description(), **_attributes(v))
            if v.name in units:
                element.set("unit", units[v.name])
            element.set("start", _start_text(v, starts[v.name]))
            for size in slot.shape:
                ET.SubElement(element, "Dimension", start=str(size))
        structure = ET.SubElement(root, "ModelStructure")
        by_name = {slot.variable.name: slot for slot in slots}
        for slot in slots:
            v = slot.variable
            if v.causality == "output":
                attributes = {"valueReference": str(slot.vr)}
                inputs = [str(by_name[source].vr) for source in v.depends_on]
                attributes["dependencies"] = " ".join(inputs)
                if inputs:
                    attributes["dependenciesKind"] = " ".join("dependent" for _ in inputs)
                ET.SubElement(structure, "Output", **attributes)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def build_description(identifier: str, sources: list[str]) -> bytes:
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    configuration = ET.SubElement(root, "BuildConfiguration", modelIdentifier=identifier)
    files = ET.SubElement(configuration, "SourceFileSet", language="C99")
    for name in sources:
        ET.SubElement(files, "SourceFile", name=name)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def source_files(role: str, fmi: int) -> list[str]:
    """The C files of one FMU, in the order they are compiled (generated ones included)."""
    generated = ["variables.c"] + (["resources.c"] if role == "exogenous" else [])
    return ["model.c", *PLUMBING_SOURCES[fmi], *NUMERICS_SOURCES[role], *generated]


def check_supported(scenario) -> None:
    """Refuse, by field (an :class:`InputError`), a scenario the native FMUs do not implement."""
    if scenario.adaptation.enabled:
        options = scenario.adapting
        for field in ("calibration", "window", "samples"):  # what the native detector's storage holds
            value = getattr(options, field)
            if value > settings.NUMERICS.native_detector_limit:
                raise InputError(f"adaptation.{field}", messages.NATIVE_DETECTOR_LIMIT
                                 % (settings.NUMERICS.native_detector_limit, value))
    limit = settings.NUMERICS.native_state_limit
    if scenario.n > limit:
        raise InputError("plant.A", f"the native FMUs take n <= {limit} states (the controller's augmented "
                                    f"system is 2n), got n = {scenario.n}; use the Python-source FMUs")


def write_sources(role: str, scenario, fmi: int, folder: Path, token: str) -> list[str]:
    """Write every source file of one native FMU into ``folder``; returns the C files to compile."""
    interface = INTERFACES[role]
    sizes = dimensions(scenario)
    slots = layout(interface, sizes)
    starts = interface.start_values(scenario)
    model_folder = fmus_source_folder() / interface.model_identifier
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("model.c", "model.h"):
        shutil.copyfile(model_folder / name, folder / name)
    for path in shared_sources(role, fmi):
        shutil.copyfile(path, folder / path.name)
    for name in FMI_HEADERS[fmi]:
        shutil.copyfile(fmi_headers_folder() / name, folder / name)
    extra = adaptation_constants(scenario) if role == "controller" and scenario.adaptation.enabled else ()
    (folder / "config.h").write_text(config_header(interface, sizes, slots, token, extra), encoding="utf-8")
    for name, text in generated_headers().items():
        (folder / name).write_text(text, encoding="utf-8")
    (folder / "variables.c").write_text(variables_source(slots, starts), encoding="utf-8")
    if role == "exogenous":
        (folder / "resources.c").write_text(resources_source(scenario), encoding="utf-8")
    if "streams.c" in NUMERICS_SOURCES[role]:
        (folder / "ziggurat.h").write_text(ziggurat_header(), encoding="utf-8")
    return source_files(role, fmi)


_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.MULTILINE)
_object_cache: dict[str, Path] = {}
_object_folder: list[Path] = []


def _translation_unit_key(folder: Path, name: str, command: tuple) -> str:
    """A hash of one source file, every header it includes from ``folder`` (recursively) and the command."""
    hasher, seen, pending = hashlib.sha256(" ".join(command).encode()), set(), [name]
    while pending:
        current = pending.pop()
        if current in seen or not (folder / current).is_file():
            continue
        seen.add(current)
        text = (folder / current).read_bytes()
        hasher.update(current.encode() + b"\0" + text)
        pending += _INCLUDE.findall(text.decode("utf-8", "replace"))
    return hasher.hexdigest()


def _run(command: list[str], compiler: str, environment: dict | None = None) -> None:
    try:
        subprocess.run(command, check=True, capture_output=True, text=True, env=environment)
    except FileNotFoundError:
        raise BuildError(f"no C compiler ({compiler}) found; the native FMUs need one") from None
    except subprocess.CalledProcessError as error:
        raise BuildError(f"compiling the native FMU failed:\n{error.stderr[-3000:]}") from None


def compile_binary(folder: Path, files: list[str], target: Path, *, compiler: str | tuple = "cc",
                   flags: tuple | None = None, link_flags: tuple = (), environment: dict | None = None) -> None:
    """Compile the sources in ``folder`` into the shared library ``target`` (libc and libm only).

    Each file is compiled on its own, in parallel, and its object is kept for this process under the hash of
    its text, the headers it includes and the command: the numerics the four FMUs share, and every file of
    the next scenario's FMUs that its dimensions do not touch, are compiled once. ``compiler`` is a program or
    a command (a cross compiler with its target); ``link_flags`` go to the link only, ``environment`` to both.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    flags = COMPILER_FLAGS if flags is None else flags
    command = (compiler,) if isinstance(compiler, str) else tuple(compiler)
    compiler = " ".join(command)
    if not _object_folder:
        _object_folder.append(Path(tempfile.mkdtemp(prefix="fmu_hinf_objects_")))
        atexit.register(shutil.rmtree, _object_folder[0], True)
    compile_flags = tuple(flag for flag in flags if flag != "-shared")

    def compiled(name: str) -> Path:
        key = _translation_unit_key(folder, name, (*command, *compile_flags))
        if key not in _object_cache:
            obj = _object_folder[0] / f"{key}.o"
            _run([*command, *compile_flags, f"-I{folder}", "-c", str(folder / name), "-o", str(obj)], compiler,
                 environment)
            _object_cache[key] = obj
        return _object_cache[key]

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        objects = list(pool.map(compiled, files))
    _run([*command, *flags, *[str(obj) for obj in objects], "-o", str(target), *link_flags, "-lm"], compiler,
         environment)


def token_of(role: str, fmi: int, digest: str) -> str:
    return "{" + str(uuid.UUID(hashlib.sha256(f"{role}:{fmi}:{digest}".encode()).hexdigest()[:32])) + "}"


def build_native_fmu(role: str, scenario, fmi: int, work: Path, unique: str, description: str,
                     binaries=None) -> Path:
    """One native FMU of a scenario in ``work``; returns the path of the .fmu (not yet validated).

    ``unique`` (the FMU's digest) makes its GUID / instantiation token. ``binaries(sources, files, folder,
    identifier)`` compiles the binaries into ``folder`` (the FMU's ``binaries/``); by default, the linux64
    (x86_64-linux) one with cc.
    """
    if fmi not in FMI_VERSIONS:
        raise InputError("fmi", f"FMI version {fmi} is not one of {FMI_VERSIONS}")
    check_supported(scenario)
    interface = INTERFACES[role]
    identifier = interface.model_identifier
    token = token_of(role, fmi, unique)
    stage = work / f"{role}-fmi{fmi}"
    sources = stage / "sources"
    files = write_sources(role, scenario, fmi, sources, token)
    if binaries is None:
        compile_binary(sources, files, stage / "binaries" / PLATFORM_FOLDER[fmi] / f"{identifier}.so")
    else:
        binaries(sources, files, stage / "binaries", identifier)
    slots = layout(interface, dimensions(scenario))
    (stage / "modelDescription.xml").write_bytes(model_description(
        interface, scenario, slots, interface.start_values(scenario), token, fmi, description, files))
    if fmi == 3:
        (sources / "buildDescription.xml").write_bytes(build_description(identifier, files))
    return write_archive(stage, work / f"{identifier}-fmi{fmi}.fmu")


def native_digest(role: str, config: dict, fmi: int) -> str:
    """Names one native FMU: its C sources, this generator and what it generates from other tables, its
    configuration and the FMI version."""
    folder = fmus_source_folder()
    interface = INTERFACES[role]
    files = [folder / interface.model_identifier / name for name in ("model.c", "model.h")]
    files += shared_sources(role, fmi)
    generated = "".join(generated_headers().values()) + (ziggurat_header() if "streams.c" in NUMERICS_SOURCES[role]
                                                          else "")
    return digest(files, folder, Path(__file__).read_text(encoding="utf-8"), generated,
                  json.dumps(config, sort_keys=True), f"fmi{fmi}", " ".join(COMPILER_FLAGS))
