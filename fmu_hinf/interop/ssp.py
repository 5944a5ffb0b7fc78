"""SSP 1.0 export: the scenario's four FMUs as one system other masters can run.

``SystemStructure.ssd`` holds the components with typed connectors, every
connection, the parameter values (inline per component, and as the parameter
sets ``resources/<scenario>.<component>.ssv`` each component references) and
the ``DefaultExperiment``; the FMUs travel under ``resources/``. Each
component has its own parameter file with plain variable names: libcosim
ignores a binding's ``prefix``, so one shared, prefixed file would not do. The Brownian
increments and disturbances come from the ExogenousSource component (or, for
the worst case, from the controller's ``v_worst``), so a master needs nothing
but the file.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
from fmpy import read_model_description

from ..core.errors import InputError
from ..core.grid import TIME_TOLERANCE
from ..core.scenario import Scenario
from ..cosim.wiring import NOISE_INPUTS, OwnPlant, element_links, own_plant
from ..fmu.archive import archive_entry
from ..fmu.interface import INTERFACES, BuiltFmus, base_name, element_names

SSP_FMI_VERSION = 2
"""SSP 1.0 connects FMI 2.0 units (scalar connectors): the FMI version of the FMUs an SSP carries."""

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
for prefix, uri in (("ssd", SSD), ("ssc", SSC), ("ssv", SSV)):
    ET.register_namespace(prefix, uri)

COMPONENTS = {"plant": "plant", "reference": "reference", "exogenous": "source", "controller": "controller"}
"""Role of each FMU → its component name in the SSP."""

SCENARIO_RESOURCE = "resources/scenario.json"
"""Where a package keeps the scenario it was exported from (``fmu-hinf run FILE.ssp`` reads it)."""


def _q(namespace: str, tag: str) -> str:
    return f"{{{namespace}}}{tag}"


def connections(scenario: Scenario, plant: dict | None = None) -> list[tuple[str, str, str, str]]:
    """(start element, start connector, end element, end connector) of every connection (the wiring table; with
    ``plant``, an :attr:`~fmu_hinf.cosim.wiring.OwnPlant.names`, to a plant FMU of one's own)."""
    return [(COMPONENTS[start_role], start, COMPONENTS[end_role], end)
            for start_role, start, end_role, end in element_links(scenario, plant=plant)]


def _parameter(parent, name: str, kind: str, value: str) -> None:
    parameter = ET.SubElement(parent, _q(SSV, "Parameter"), name=name)
    ET.SubElement(parameter, _q(SSV, kind), value=value)


def _start_text(variable) -> str:
    if variable.type == "Boolean":
        return "true" if str(variable.start).lower() in ("true", "1") else "false"
    if variable.type == "Integer":
        return str(int(float(variable.start)))
    return repr(float(variable.start))


def check_fmi_version(fmi: int) -> None:
    """Refuse, by field, FMUs of an FMI version an SSP 1.0 cannot connect."""
    if fmi != SSP_FMI_VERSION:
        raise InputError("fmi", "SSP 1.0 connects FMI 2.0 FMUs (its connectors are scalars); export the native "
                                "FMI 2.0 FMUs, or load the FMI 3.0 ones into your tool one by one")


def ssp_target(path) -> Path:
    """The .ssp file to write, checked before any work: not a folder, in a folder that exists (it is created
    when it does not) and can be written."""
    path = Path(path)
    if path.is_dir():
        raise InputError("output", f"{path} is a folder; give the name of the .ssp file to write in it, such as "
                                   f"{path / 'loop.ssp'}")
    folder = path.parent
    if folder.exists() and not folder.is_dir():
        raise InputError("output", f"{folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("output", f"cannot create the folder {folder}: {exc.strerror}") from None
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise InputError("output", f"{path} cannot be written")
    return path


def export_ssp(scenario: Scenario, path, fmus: BuiltFmus, *, plant=None, connect: dict | None = None,
               scenario_data: dict | None = None) -> Path:
    """Write the scenario as an SSP 1.0 package.

    Parameters
    ----------
    scenario : Scenario
    path : path of the .ssp to write (its folder is created when it does not exist)
    fmus : BuiltFmus
        The FMUs to package.
    plant : path, optional
        Your own FMI 2.0 plant FMU, in place of the scenario's StochasticPlant: the controller (designed
        from the scenario's model of the plant) then drives it. It keeps its own parameter values.
    connect : dict, optional
        The plant's connectors (``x[1]``, ``u[1]``, ``dW``, ``v1[1]``, …) → your plant's variable names,
        for those that differ. Noise inputs your plant does not have stay unconnected.
    scenario_data : dict, optional
        The scenario in the layout of a scenario file (``fmu_hinf.app.scenario_files.scenario_to_dict``),
        stored as :data:`SCENARIO_RESOURCE` so that ``fmu-hinf run FILE.ssp`` runs the package as exported
        (``fmu-hinf export-ssp`` stores it).

    Returns
    -------
    Path

    Examples
    --------
    >>> import tempfile, zipfile
    >>> from pathlib import Path
    >>> from fmu_hinf import build_fmus, load_scenario
    >>> scenario = load_scenario("example1")
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     ssp = export_ssp(scenario, Path(folder) / "example1.ssp", build_fmus(scenario, folder))
    ...     "SystemStructure.ssd" in zipfile.ZipFile(ssp).namelist()
    True
    """
    check_fmi_version(fmus.fmi_version)
    path = ssp_target(path)
    sources = dict(fmus.paths)
    names = None
    if plant is not None:
        own = own_plant(scenario, plant, connect, fmi=(SSP_FMI_VERSION,), why="an SSP 1.0 takes FMI 2.0 FMUs")
        sources["plant"], names = own.path, own.names
        if any(Path(sources[role]).name == sources["plant"].name for role in COMPONENTS if role != "plant"):
            raise InputError("plant", f"{sources['plant'].name} has the file name of one of the other FMUs; "
                                      "rename it")
    elif connect:
        raise InputError("connect", "renames the connectors of your own plant FMU; give it with --plant")
    root = ET.Element(_q(SSD, "SystemStructureDescription"), version="1.0", name=scenario.name)
    system = ET.SubElement(root, _q(SSD, "System"), name=scenario.name,
                           description=scenario.title or scenario.name)
    elements = ET.SubElement(system, _q(SSD, "Elements"))
    parameter_files = {}
    for role, component_name in COMPONENTS.items():
        fmu = sources[role]
        description = read_model_description(str(fmu))
        component = ET.SubElement(elements, _q(SSD, "Component"), name=component_name,
                                  type="application/x-fmu-sharedlibrary", source=f"resources/{fmu.name}")
        connectors = ET.SubElement(component, _q(SSD, "Connectors"))
        for variable in description.modelVariables:
            if variable.causality in ("input", "output", "parameter"):
                connector = ET.SubElement(connectors, _q(SSD, "Connector"), name=variable.name,
                                          kind=variable.causality)
                ET.SubElement(connector, _q(SSC, variable.type))
        values = ET.Element(_q(SSV, "ParameterSet"), version="1.0", name=scenario.name)
        listed = ET.SubElement(values, _q(SSV, "Parameters"))
        for variable in description.modelVariables:
            if variable.causality == "parameter":
                _parameter(listed, variable.name, variable.type, _start_text(variable))
        bindings = ET.SubElement(component, _q(SSD, "ParameterBindings"))
        inline = ET.SubElement(ET.SubElement(bindings, _q(SSD, "ParameterBinding")), _q(SSD, "ParameterValues"))
        inline.append(values)
        source = f"resources/{scenario.name}.{component_name}.ssv"
        ET.SubElement(bindings, _q(SSD, "ParameterBinding"), source=source)
        parameter_files[source] = values
    wiring = ET.SubElement(system, _q(SSD, "Connections"))
    for start_element, start_connector, end_element, end_connector in connections(scenario, plant=names):
        ET.SubElement(wiring, _q(SSD, "Connection"), startElement=start_element, startConnector=start_connector,
                      endElement=end_element, endConnector=end_connector)
    ET.SubElement(root, _q(SSD, "DefaultExperiment"), startTime=repr(scenario.t0), stopTime=repr(scenario.Tf))
    ET.indent(root)
    staged = path.with_name(path.name + ".part")  # a reader never sees half a package
    with zipfile.ZipFile(staged, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(archive_entry("SystemStructure.ssd"),
                         ET.tostring(root, encoding="unicode", xml_declaration=True))
        for source, values in parameter_files.items():
            ET.indent(values)
            archive.writestr(archive_entry(source), ET.tostring(values, encoding="unicode", xml_declaration=True))
        for role in COMPONENTS:
            archive.writestr(archive_entry(f"resources/{Path(sources[role]).name}"), Path(sources[role]).read_bytes())
        if scenario_data is not None:
            archive.writestr(archive_entry(SCENARIO_RESOURCE), json.dumps(scenario_data, indent=1, allow_nan=False))
    os.replace(staged, path)
    return path


@dataclass(frozen=True)
class Package:
    """An SSP package opened to run in fmu-hinf's master (:func:`open_package`)."""

    path: Path
    scenario_data: dict | None
    """The scenario the package was exported from (:data:`SCENARIO_RESOURCE`), None when it has none."""
    fmus: dict
    """Component name → the FMU, extracted."""
    connections: frozenset
    """(start element, start connector, end element, end connector) of every connection."""
    parameters: dict
    """Component name → ``{parameter: text}``: what its parameter bindings set, later bindings over earlier."""


@contextmanager
def open_package(path):
    """Read an SSP package (the .ssd with ``fmpy.ssp.ssd.read_ssd``) and extract its FMUs; they are removed again
    at the end of the ``with`` block.

    Raises
    ------
    InputError
        On ``ssp`` for a file that is not an SSP package, or whose components are not the four of an fmu-hinf
        loop (plant, reference, source, controller) or are not FMUs inside it.
    """
    from fmpy.ssp.ssd import read_ssd
    path = Path(path)
    if not path.is_file():
        raise InputError("ssp", f"{str(path)!r} does not exist")
    try:
        ssd = read_ssd(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises what zipfile and lxml raise, and a bare Exception
        raise InputError("ssp", f"{path.name} is not an SSP package: {str(exc).splitlines()[0]}") from None
    components = {element.name: element for element in ssd.system.elements}
    missing = [name for name in COMPONENTS.values() if name not in components]
    if missing:
        raise InputError("ssp", f"{path.name} has no component {missing[0]!r}: fmu-hinf runs a package of the "
                                f"components {', '.join(COMPONENTS.values())} (as export-ssp writes it)")
    folder = Path(tempfile.mkdtemp(prefix="fmu_hinf_ssp_"))
    try:
        fmus, parameters = {}, {}
        with zipfile.ZipFile(path) as archive:
            entries = set(archive.namelist())
            for name in COMPONENTS.values():
                source = components[name].source or ""
                if source not in entries or not source.endswith(".fmu"):
                    raise InputError("ssp", f"{path.name}: the component {name!r} is {source!r}, not an FMU in the "
                                            "package")
                fmus[name] = folder / name / Path(source).name
                fmus[name].parent.mkdir()
                fmus[name].write_bytes(archive.read(source))
                values = {}
                for binding in components[name].parameterBindings:
                    prefix = binding.prefix or ""
                    for parameter_set in binding.parameterValues:
                        for parameter in parameter_set.parameters:
                            values[parameter.name[len(prefix):] if parameter.name.startswith(prefix)
                                   else parameter.name] = parameter.value
                parameters[name] = values
            scenario_data = json.loads(archive.read(SCENARIO_RESOURCE)) if SCENARIO_RESOURCE in entries else None
        links = frozenset((c.startElement, c.startConnector, c.endElement, c.endConnector)
                          for c in ssd.system.connections)
        yield Package(path, scenario_data, fmus, links, parameters)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _same(text, value, kind: str) -> bool:
    if kind == "Boolean":
        return (str(text).lower() in ("true", "1")) == bool(value)
    try:
        return (int(float(text)) if kind == "Integer" else float(text)) == value
    except (TypeError, ValueError):
        return False


def package_loop(package: Package, scenario: Scenario, scenario_origin: str) -> tuple[BuiltFmus, OwnPlant, dict]:
    """What fmu-hinf's master runs of a package: the FMUs, the plant (connected as the package says) and the
    parameters its bindings give the plant.

    The package must be this scenario's loop: its connections those of the wiring table, to a plant of any
    names (a noise input the plant does not take may stay unconnected), and every parameter of the reference,
    the source and the controller — its start value, or what a parameter set gives it — the scenario's
    (``scenario_origin`` names where the scenario came from, for the message). The master's schedule, its
    checks and the figures come from the scenario, so a parameter set edited in the package is refused rather
    than silently run as something else; the plant's bindings are its own and are applied.

    Raises
    ------
    InputError
        On ``ssp``, naming the connection or the parameter that differs.
    """
    name = package.path.name
    for role, component in COMPONENTS.items():
        if role == "plant":
            continue
        description = read_model_description(str(package.fmus[component]))
        variables = {variable.name: variable for variable in description.modelVariables}
        given = package.parameters[component]
        starts = INTERFACES[role].start_values(scenario)
        expected = {element for variable, value in starts.items() for element, _ in element_names(variable,
                                                                                                   value.shape)}
        known = {base_name(element) for element in expected}
        differ = sorted((expected - set(variables)) | {element for element in variables if base_name(element) in known
                                                       and element not in expected})
        if differ:  # other dimensions (or a controller that adapts where the other does not)
            raise InputError("ssp", f"{name}: its {component} is not the one {scenario_origin} makes ({differ[0]} is "
                                    f"in one of them only): the package's FMUs are not of that scenario")
        for variable, value in starts.items():
            if (role, variable) == ("exogenous", "seed"):
                continue  # the run's seed is set at initialization (the scenario's, or --seed)
            kind = INTERFACES[role].variable(variable).type
            for element, index in element_names(variable, value.shape):
                text = given.get(element, variables[element].start)
                if variables[element].causality == "parameter" and not _same(text, value[index], kind):
                    where = "a parameter set in the package" if element in given else "the FMU's start value"
                    raise InputError("ssp", f"{name}: {component}.{element} is {text} ({where}), {scenario_origin} "
                                            f"says {value[index]!r}; fmu-hinf's master takes its schedule, checks "
                                            f"and figures from the scenario: export the package again from it")
    ours = connections(scenario)
    names = {}
    for start, connector, end, target in ours:
        if start == "plant":
            found = [c for c in package.connections if c[0] == "plant" and c[2:] == (end, target)]
            element, side = connector, f"from the plant to {end}.{target}"
        elif end == "plant":
            found = [c for c in package.connections if c[:2] == (start, connector) and c[2] == "plant"]
            element, side = target, f"from {start}.{connector} to the plant"
        else:
            continue
        if len(found) == 1:
            names[element] = found[0][1] if start == "plant" else found[0][3]
        elif found or base_name(element) not in NOISE_INPUTS:
            raise InputError("ssp", f"{name} has {len(found)} connections {side}, where fmu-hinf's loop has one "
                                    f"(the plant's {element})")
    plant = own_plant(scenario, package.fmus["plant"], names)
    expected = set(connections(scenario, plant=plant.names))
    for wrong, verb, theirs in ((expected - package.connections, "lacks", "has"),
                                (package.connections - expected, "has", "does not have")):
        if wrong:
            start, connector, end, target = sorted(wrong)[0]
            raise InputError("ssp", f"{name} {verb} the connection {start}.{connector} → {end}.{target}, which "
                                    f"fmu-hinf's loop for {scenario.name} {theirs}")
    plant_variables = {variable.name: variable for variable in read_model_description(str(plant.path)).modelVariables}
    settings = {}
    for parameter, text in package.parameters["plant"].items():
        variable = plant_variables.get(parameter)
        if variable is None:
            raise InputError("ssp", f"{name}: a parameter set gives the plant {parameter!r}, which "
                                    f"{plant.path.name} does not have")
        if str(text) != str(variable.start):  # its own start value needs no setting
            settings[parameter] = (str(text).lower() in ("true", "1") if variable.type == "Boolean" else
                                   int(float(text)) if variable.type in ("Integer", "Int32") else float(text))
    controller = package.fmus["controller"]
    with zipfile.ZipFile(controller) as archive:
        native = any(entry.startswith("sources/") and entry.endswith(".c") for entry in archive.namelist())
    version = read_model_description(str(controller)).fmiVersion.split(".")[0]
    variant = f"native-fmi{version}" if native else "python"
    fmus = BuiltFmus(scenario.name, controller.parent, {role: package.fmus[component]
                                                        for role, component in COMPONENTS.items()}, variant)
    return fmus, plant, {"plant": settings} if settings else {}


def uniform_step(scenario: Scenario) -> float:
    """The scenario's step when its grid is uniform (what fixed-step masters need), else an error."""
    steps = np.diff(scenario.grid())
    if np.abs(steps - scenario.h).max() > TIME_TOLERANCE * scenario.h:
        raise InputError("stages.h", f"h = {scenario.h:g} does not divide the sample times, T1 and Tf, so the grid "
                                     "is not uniform; fixed-step masters (ecos, libcosim) need a uniform grid")
    return scenario.h
