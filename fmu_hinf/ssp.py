"""SSP 1.0 export: the scenario's four FMUs as one system other masters can run (layer 5).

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

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
from fmpy import read_model_description

from .build import BuiltFmus, ensure_fmus
from .disturbances import SIGNALS
from .scenario import Scenario, load_scenario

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
    """(start element, start connector, end element, end connector) of every connection."""
    n, nu = scenario.n, scenario.plant.nu
    sizes = dict(zip(SIGNALS, (scenario.plant.nv1, scenario.plant.nv2, scenario.B3.shape[1])))
    links = [("plant", f"x[{i}]", "controller", f"x[{i}]") for i in range(1, n + 1)]
    links += [("reference", f"xr[{i}]", "controller", f"xr[{i}]") for i in range(1, n + 1)]
    links += [("controller", f"u[{k}]", "plant", f"u[{k}]") for k in range(1, nu + 1)]
    links.append(("source", "dW", "plant", "dW"))
    targets = {"v1": "plant", "v2": "plant", "v3": "reference"}
    offset = 0
    for name in SIGNALS:
        for k in range(1, sizes[name] + 1):
            if scenario.worst_case:
                links.append(("controller", f"v_worst[{offset + k}]", targets[name], f"{name}[{k}]"))
            else:
                links.append(("source", f"{name}[{k}]", targets[name], f"{name}[{k}]"))
        offset += sizes[name]
    return links


def _parameter(parent, name: str, kind: str, value: str) -> None:
    parameter = ET.SubElement(parent, _q(SSV, "Parameter"), name=name)
    ET.SubElement(parameter, _q(SSV, kind), value=value)


def _start_text(variable) -> str:
    if variable.type == "Boolean":
        return "true" if str(variable.start).lower() in ("true", "1") else "false"
    if variable.type == "Integer":
        return str(int(float(variable.start)))
    return repr(float(variable.start))


def export_ssp(scenario, path, fmus: BuiltFmus | None = None) -> Path:
    """Write the scenario as an SSP 1.0 package.

    Parameters
    ----------
    scenario : Scenario, name or path
    path : path of the .ssp to write
    fmus : BuiltFmus, optional
        The FMUs to package (default: built or reused in ``fmu-build/<scenario>``).

    Returns
    -------
    Path
    """
    scenario: Scenario = load_scenario(scenario)
    fmus = fmus or ensure_fmus(scenario)
    path = Path(path)
    root = ET.Element(_q(SSD, "SystemStructureDescription"), version="1.0", name=scenario.name)
    system = ET.SubElement(root, _q(SSD, "System"), name=scenario.name,
                           description=scenario.title or scenario.name)
    elements = ET.SubElement(system, _q(SSD, "Elements"))
    parameter_files = {}
    for role, component_name in COMPONENTS.items():
        fmu = fmus[role]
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
        ET.SubElement(wiring, _q(SSD, "Connection"), startElement=start_element, startConnector=start_connector,
                      endElement=end_element, endConnector=end_connector)
    ET.SubElement(root, _q(SSD, "DefaultExperiment"), startTime=repr(scenario.t0), stopTime=repr(scenario.Tf))
    ET.indent(root)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("SystemStructure.ssd", ET.tostring(root, encoding="unicode", xml_declaration=True))
        for source, values in parameter_files.items():
            ET.indent(values)
            archive.writestr(source, ET.tostring(values, encoding="unicode", xml_declaration=True))
        for role in COMPONENTS:
            archive.write(fmus[role], f"resources/{fmus[role].name}")
    return path


def uniform_step(scenario: Scenario) -> float:
    """The scenario's step when its grid is uniform (what fixed-step masters need), else an error."""
    from .engine import communication_grid
    from .errors import InputError
    steps = np.diff(communication_grid(scenario))
    if np.abs(steps - scenario.h).max() > 1e-9 * scenario.h:
        raise InputError("stages.h", f"h = {scenario.h:g} does not divide the sample times, T1 and Tf, so the grid "
                                     "is not uniform; fixed-step masters (ecos, libcosim) need a uniform grid")
    return scenario.h
