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

import os
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
from fmpy import read_model_description

from ..core.errors import InputError
from ..core.grid import TIME_TOLERANCE
from ..core.scenario import Scenario
from ..cosim.wiring import element_links
from ..fmu.archive import archive_entry
from ..fmu.interface import BuiltFmus

SSP_FMI_VERSION = 2
"""SSP 1.0 connects FMI 2.0 units (scalar connectors): the FMI version of the FMUs an SSP carries."""

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
for prefix, uri in (("ssd", SSD), ("ssc", SSC), ("ssv", SSV)):
    ET.register_namespace(prefix, uri)

COMPONENTS = {"plant": "plant", "reference": "reference", "exogenous": "source", "controller": "controller"}
"""Role of each FMU → its component name in the SSP."""


def _q(namespace: str, tag: str) -> str:
    return f"{{{namespace}}}{tag}"


def connections(scenario: Scenario) -> list[tuple[str, str, str, str]]:
    """(start element, start connector, end element, end connector) of every connection (the wiring table)."""
    return [(COMPONENTS[start_role], start, COMPONENTS[end_role], end)
            for start_role, start, end_role, end in element_links(scenario)]


def _parameter(parent, name: str, kind: str, value: str) -> None:
    parameter = ET.SubElement(parent, _q(SSV, "Parameter"), name=name)
    ET.SubElement(parameter, _q(SSV, kind), value=value)


def _start_text(variable) -> str:
    if variable.type == "Boolean":
        return "true" if str(variable.start).lower() in ("true", "1") else "false"
    if variable.type == "Integer":
        return str(int(float(variable.start)))
    return repr(float(variable.start))


def _own_plant(scenario: Scenario, plant, names: dict | None) -> tuple[Path, dict]:
    """Check a user's plant FMU against the connections it must carry; the plant element → its variable name.

    The state outputs and the control inputs must be there (under their own names or mapped by ``names``);
    a noise input (dW, v1, v2) the FMU does not have is left unconnected: such a plant brings its own noise.
    """
    plant = Path(plant)
    if not plant.is_file():
        raise InputError("plant", f"{str(plant)!r} does not exist")
    description = read_model_description(str(plant))
    if not description.fmiVersion.startswith("2"):
        raise InputError("plant", f"{plant.name} is FMI {description.fmiVersion}; an SSP 1.0 takes FMI 2.0 FMUs")
    variables = {variable.name: variable for variable in description.modelVariables}
    names = dict(names or {})
    ours = {end for _, _, end_role, end in element_links(scenario) if end_role == "plant"}
    ours |= {start for start_role, start, _, _ in element_links(scenario) if start_role == "plant"}
    unknown = sorted(set(names) - ours)
    if unknown:
        raise InputError("connect", f"{', '.join(unknown)} is not a connector of the plant; they are "
                                    f"{', '.join(sorted(ours))}")
    mapping = {}
    for element in sorted(ours):
        name = names.get(element, element)
        causality = "output" if element.startswith("x[") else "input"
        variable = variables.get(name)
        if variable is None and element.split("[")[0] in ("dW", "v1", "v2") and element not in names:
            continue  # the plant's own noise
        if variable is None:
            raise InputError("connect", f"{plant.name} has no variable {name!r} for the plant's {element}; "
                                        f"map it with --connect {element}=NAME")
        if variable.causality != causality:
            raise InputError("connect", f"{plant.name}'s {name!r} is an {variable.causality}, the plant's {element} "
                                        f"needs an {causality}")
        mapping[element] = name
    return plant, mapping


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


def export_ssp(scenario: Scenario, path, fmus: BuiltFmus, *, plant=None, connect: dict | None = None) -> Path:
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
    rename = {}
    if plant is not None:
        sources["plant"], rename = _own_plant(scenario, plant, connect)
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
    for start_element, start_connector, end_element, end_connector in connections(scenario):
        if plant is not None and start_element == "plant":  # your plant: its names
            start_connector = rename[start_connector]
        elif plant is not None and end_element == "plant":
            if end_connector not in rename:
                continue  # a noise input your plant does not have
            end_connector = rename[end_connector]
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
    os.replace(staged, path)
    return path


def uniform_step(scenario: Scenario) -> float:
    """The scenario's step when its grid is uniform (what fixed-step masters need), else an error."""
    steps = np.diff(scenario.grid())
    if np.abs(steps - scenario.h).max() > TIME_TOLERANCE * scenario.h:
        raise InputError("stages.h", f"h = {scenario.h:g} does not divide the sample times, T1 and Tf, so the grid "
                                     "is not uniform; fixed-step masters (ecos, libcosim) need a uniform grid")
    return scenario.h
