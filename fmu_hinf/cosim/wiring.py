"""How the four FMUs connect, written once: the master and the SSP export both read this table.

Each connection joins an output of one role to an input of another, variable
by variable; :func:`element_links` expands them to FMI element names for a
scenario. With the worst-case disturbance, the controller's ``v_worst`` feeds
v1, v2 and v3 in place of the ExogenousSource's signals (v_worst = [v1; v2; v3]).

Examples
--------
>>> from fmu_hinf import load_scenario
>>> links = element_links(load_scenario("example1"))
>>> links[:3]
[('plant', 'x[1]', 'controller', 'x[1]'), ('reference', 'xr[1]', 'controller', 'xr[1]'), ('controller', 'u[1]', 'plant', 'u[1]')]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..fmu.interface import INTERFACES, base_name, dimensions, element_names


@dataclass(frozen=True)
class Connection:
    """``start_role.start`` (an output) feeds ``end_role.end`` (an input), element by element."""

    start_role: str
    start: str
    end_role: str
    end: str


CONNECTIONS = (
    Connection("plant", "x", "controller", "x"),
    Connection("reference", "xr", "controller", "xr"),
    Connection("controller", "u", "plant", "u"),
    Connection("exogenous", "dW", "plant", "dW"),
    Connection("exogenous", "v1", "plant", "v1"),
    Connection("exogenous", "v2", "plant", "v2"),
    Connection("exogenous", "v3", "reference", "v3"),
)
"""The connections of the four FMUs with the scenario's open-loop disturbances."""

DISTURBANCE_TARGETS = {"v1": "plant", "v2": "plant", "v3": "reference"}
"""Which role each disturbance enters."""


def _check_table() -> None:
    for connection in CONNECTIONS:
        start = INTERFACES[connection.start_role].variable(connection.start)
        end = INTERFACES[connection.end_role].variable(connection.end)
        if start.causality != "output" or end.causality != "input" or start.shape != end.shape:
            raise AssertionError(f"the wiring {connection} does not join an output to an input of its shape")


_check_table()


def element_links(scenario: Scenario, *, worst_case: bool | None = None,
                  plant: dict | None = None) -> list[tuple[str, str, str, str]]:
    """(start role, start element, end role, end element) of every connection, for a scenario's dimensions.

    ``worst_case`` (default: the scenario's) routes the controller's ``v_worst`` to v1, v2, v3. ``plant`` (an
    :attr:`OwnPlant.names`) puts a plant FMU of one's own in: its variables' names on the plant side, and no
    connection to a noise input it does not have.
    """
    if plant is not None:
        links = []
        for start_role, start, end_role, end in element_links(scenario, worst_case=worst_case):
            if end_role == "plant" and end not in plant:
                continue  # a noise input the plant does not have: it brings its own noise
            links.append((start_role, plant[start] if start_role == "plant" else start, end_role,
                          plant[end] if end_role == "plant" else end))
        return links
    worst_case = scenario.worst_case if worst_case is None else worst_case
    sizes = dimensions(scenario)
    links = []
    for connection in CONNECTIONS:
        if worst_case and connection.start in SIGNALS:
            continue
        shape = INTERFACES[connection.end_role].variable(connection.end).dimensions(sizes)
        links += [(connection.start_role, start, connection.end_role, end) for (start, _), (end, _)
                  in zip(element_names(connection.start, shape), element_names(connection.end, shape))]
    if worst_case:
        offset = 0
        for name in SIGNALS:
            size = sizes["n" + name]
            links += [("controller", f"v_worst[{offset + k}]", DISTURBANCE_TARGETS[name], f"{name}[{k}]")
                      for k in range(1, size + 1)]
            offset += size
    return links


NOISE_INPUTS = ("dW", "v1", "v2")
"""The plant's inputs that a plant bringing its own noise may lack (they then stay unconnected)."""


@dataclass(frozen=True)
class OwnPlant:
    """A plant FMU of one's own in place of the scenario's StochasticPlant, checked against the connections it
    must carry (:func:`own_plant`)."""

    path: Path
    names: dict
    """The plant's element (``x[1]``, ``u[1]``, ``dW``, ``v1[1]`` …) → the FMU's variable for it; a noise input
    the FMU does not have is not there."""
    fmi: int
    can_save_state: bool
    """Whether the FMU can get, set and serialise its state (the fork at T1 restores one)."""
    own_noise: tuple = ()
    """The noise inputs it does not have: it brings its own noise."""


def _fmi3_element(variables: dict, name: str):
    """The FMI 3.0 array variable that holds the element ``name`` (``x[2]``), or None."""
    array = variables.get(base_name(name))
    if array is None or "[" not in name or not array.dimensions:
        return None
    try:
        index = [int(i) for i in name[name.index("[") + 1:-1].split(",")]
        shape = [int(d.start if d.start is not None else d.variable.start) for d in array.dimensions]
    except (ValueError, AttributeError, TypeError):
        return None
    inside = len(index) == len(shape) and all(1 <= i <= size for i, size in zip(index, shape))
    return array if inside else None


def own_plant(scenario: Scenario, path, names: dict | None = None, *, fmi: tuple = (2, 3),
              why: str = "fmu-hinf's master runs FMI 2.0 and 3.0 co-simulation FMUs") -> OwnPlant:
    """Check a plant FMU of one's own against the connections it must carry.

    The state outputs ``x[i]`` and the control inputs ``u[j]`` must be there, under their own names or mapped
    by ``names`` (the plant's element → the FMU's name), with their causality and a Real (FMI 3.0: Float64)
    type; a noise input (dW, v1, v2) the FMU does not have is left unconnected: such a plant brings its own
    noise. ``fmi`` are the FMI versions taken, ``why`` says why when another is given.

    Raises
    ------
    InputError
        On ``plant`` for a file that is not an FMU of those versions that co-simulates, and on ``connect`` for
        a connector the plant lacks (with the ``--connect`` that maps it) or that has the wrong causality or type.
    """
    from fmpy import read_model_description
    path = Path(path)
    if not path.is_file():
        raise InputError("plant", f"{str(path)!r} does not exist")
    try:
        description = read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises what its zip and XML readers raise
        raise InputError("plant", f"{path.name} is not an FMU ({type(exc).__name__}: {exc})") from None
    version = int(description.fmiVersion.split(".")[0])
    if version not in fmi:
        raise InputError("plant", f"{path.name} is FMI {description.fmiVersion}; {why}")
    if description.coSimulation is None:
        raise InputError("plant", f"{path.name} is a model-exchange FMU only; {why}")
    variables = {variable.name: variable for variable in description.modelVariables}
    names = dict(names or {})
    links = element_links(scenario)
    ours = {end for _, _, end_role, end in links if end_role == "plant"}
    ours |= {start for start_role, start, _, _ in links if start_role == "plant"}
    unknown = sorted(set(names) - ours)
    if unknown:
        raise InputError("connect", f"{', '.join(unknown)} is not a connector of the plant; they are "
                                    f"{', '.join(sorted(ours))}")
    mapping, own_noise, arrays, missing = {}, [], {}, []
    real = "Float64" if version == 3 else "Real"
    for element in sorted(ours, key=lambda element: (not element.startswith("x["), element)):  # outputs first
        name = names.get(element, element)
        causality = "output" if element.startswith("x[") else "input"
        variable = variables.get(name) or (_fmi3_element(variables, name) if version == 3 else None)
        if variable is None and base_name(element) in NOISE_INPUTS and element not in names:
            own_noise.append(element)
            continue
        if variable is None:
            missing.append((element, name))
            continue
        if variable.causality != causality:
            raise InputError("connect", f"{path.name}'s {name!r} is an {variable.causality}, the plant's {element} "
                                        f"needs an {causality}")
        if variable.type != real:
            raise InputError("connect", f"{path.name}'s {name!r} is of type {variable.type}, the plant's {element} "
                                        f"needs a {real}")
        if causality == "input" and variable.dimensions:
            arrays.setdefault(variable.name, set()).add(name)
        mapping[element] = name
    if missing:
        raise InputError("connect", f"{path.name} has " + ", ".join(f"no variable {name!r} for the plant's {element}"
                                                                    for element, name in missing)
                         + f"; map {'it' if len(missing) == 1 else 'them'} with "
                         + " ".join(f"--connect {element}=NAME" for element, _ in missing))
    for array, elements in arrays.items():  # an FMI 3.0 array is set whole, so the loop must set each element
        size = int(np.prod([int(d.start if d.start is not None else d.variable.start)
                            for d in variables[array].dimensions]))
        if len(elements) != size:
            raise InputError("connect", f"{path.name}'s {array} has {size} elements and the plant's inputs set "
                                        f"{len(elements)} of them; an FMI 3.0 array is set whole")
    co = description.coSimulation
    return OwnPlant(path, mapping, version, bool(co.canGetAndSetFMUstate and co.canSerializeFMUstate),
                    tuple(own_noise))
