"""Every choice a user makes by name, its values, its default and its FMI code — one table.

A scenario file names a value (``scheme = "em"``); an FMU carries it as an
Integer parameter whose code is the value's 1-based position (``scheme = 2``).
Both directions, the defaults, the command line's choices, the FMU variable
descriptions and the native FMUs' constants are read off :data:`CHOICES`.

Examples
--------
>>> SCHEME.code("em"), SCHEME.value(2), SCHEME.default
(2, 'em', 'milstein')
>>> THEOREM3.default, THEOREM3.code(THEOREM3.default)
('effort', 2)
>>> print(METHOD.legend())
1 = riccati (Newton's method on the Riccati equation, no SDP solver), 2 = lmi (LMIs in cvxpy)
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import InputError
from .settings import NUMERICS
from .validation import as_positive


@dataclass(frozen=True)
class Choice:
    """A named option with a fixed list of values.

    Attributes
    ----------
    name : str
        Short name (``"scheme"``), as the command line and the FMUs call it.
    field : str
        Where it lives in a scenario file (``"simulation.scheme"``).
    values : tuple of str
        The allowed values; a value's FMI code is its 1-based position.
    meanings : tuple of str
        One phrase per value.
    default_index : int
        Which value is the default (the first unless said): codes stay the values' positions, so a default
        can change without changing what an FMU's Integer means.
    """

    name: str
    field: str
    values: tuple
    meanings: tuple
    default_index: int = 0

    @property
    def default(self) -> str:
        return self.values[self.default_index]

    def code(self, value: str) -> int:
        """The FMI code of a value (checked)."""
        return self.values.index(self.check(value)) + 1

    def value(self, code: int) -> str:
        """The value of an FMI code; ``InputError`` for a code that is not one."""
        if isinstance(code, bool) or int(code) != code or not 1 <= code <= len(self.values):
            raise InputError(self.name, f"{code!r} is not a code of {self.name}; {self.legend()}")
        return self.values[int(code) - 1]

    def check(self, value, field: str | None = None) -> str:
        """``value`` itself when it is allowed, else an ``InputError`` naming the field and the choices."""
        if not isinstance(value, str) or value not in self.values:
            raise InputError(field or self.field, f"unknown value {value!r}; choose one of {', '.join(self.values)}")
        return value

    def legend(self) -> str:
        """``1 = milstein (…), 2 = em (…)``: what the codes mean."""
        return ", ".join(f"{index} = {value} ({meaning})"
                         for index, (value, meaning) in enumerate(zip(self.values, self.meanings), start=1))


SCHEME = Choice("scheme", "simulation.scheme", ("milstein", "em"),
                ("Milstein, strong order 1", "Euler-Maruyama, strong order 1/2"))
ESTIMATOR = Choice("estimator", "design.estimator", ("difference", "logm"),
                   ("forward-difference least squares, Theorem 1", "matrix logarithm of the one-step transition"))
METHOD = Choice("method", "design.method", ("riccati", "lmi"),
                ("Newton's method on the Riccati equation, no SDP solver", "LMIs in cvxpy"))
THEOREM3 = Choice("theorem3", "design.theorem3", ("min-norm", "effort"),
                  ("smallest-norm K3 that attains rho", "u'Ru added, rho minimised over K3"), default_index=1)
"""The default is ``effort``: where the open loop already attains ρ in stage 3 — on all three of the paper's
examples — the min-norm gain is K3 = 0, and stage 3 then tracks worse than staying in stage 2 (docs/stages.md)."""
CHOICES = {choice.name: choice for choice in (SCHEME, ESTIMATOR, METHOD, THEOREM3)}
"""Every named choice, by its short name."""

DEFAULT_MARGIN = NUMERICS.design_margin
"""Design margin ε relative to ‖Q‖₂ of the inequality solved: designs satisfy ``H(P) = −ε‖Q‖I``, a strict
certificate."""


@dataclass(frozen=True)
class DesignOptions:
    """How the controller designs its gains at tN (the ``[design]`` table of a scenario).

    Examples
    --------
    >>> DesignOptions(theorem3="effort").method
    'riccati'
    >>> DesignOptions(method="newton")
    Traceback (most recent call last):
    ...
    fmu_hinf.core.errors.InputError: design.method: unknown value 'newton'; choose one of riccati, lmi
    """

    estimator: str = ESTIMATOR.default
    method: str = METHOD.default
    theorem3: str = THEOREM3.default
    discount: float = 0.0
    margin: float = DEFAULT_MARGIN

    def __post_init__(self):
        for choice in (ESTIMATOR, METHOD, THEOREM3):
            choice.check(getattr(self, choice.name))
        object.__setattr__(self, "discount", as_positive("design.discount", self.discount, allow_zero=True))
        object.__setattr__(self, "margin", as_positive("design.margin", self.margin, allow_zero=True))
