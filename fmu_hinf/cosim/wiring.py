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

from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..fmu.interface import INTERFACES, dimensions, element_names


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


def element_links(scenario: Scenario, *, worst_case: bool | None = None) -> list[tuple[str, str, str, str]]:
    """(start role, start element, end role, end element) of every connection, for a scenario's dimensions.

    ``worst_case`` (default: the scenario's) routes the controller's ``v_worst`` to v1, v2, v3.
    """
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
