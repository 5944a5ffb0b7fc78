"""The messages the Python-source FMUs and the native ones share: one printf-style template each.

A message that both variants of an FMU give is written once, here, as a C format (``%s``, ``%d``, ``%.9g``),
which Python's ``%`` operator fills the same way; the native build generates ``messages.h`` from this table
(:func:`c_header`), so a native FMU says, to the character, what the Python one says.

Examples
--------
>>> (LATE_SAMPLE % (1, 0.05, 0.06, 0.01))[:52]
'sample of xr taken late: sample 1 is due at t = 0.05'
"""

from __future__ import annotations

LATE_SAMPLE = ("sample of xr taken late: sample %d is due at t = %.9g and was taken at t = %.9g, %.3g s late, "
               "because the master's communication points miss the observation times; the estimate uses the "
               "times the samples were taken (said for the first late sample only)")
"""The controller, once, at the first sample it takes later than its observation time: (sample, due, taken,
how late)."""

NOT_FINITE_OUTPUT = ("%s is not finite at t = %g: %s diverges beyond what a double holds (check its parameters "
                     "and inputs)")
"""A step that leaves an output that is not a number: (output, time, unit)."""

STEP_VARIANCE = ("the master stepped h = %.17g from t = %.17g, but dW was drawn for the grid's step %.17g: its "
                 "variance does not match the step")
"""The noise source, at a step other than the grid's: (h, t, the grid's step)."""

INFEASIBLE_THEOREM2 = "ρ = %.6g is infeasible for Theorem 2 (%s); Theorem 2 meets every ρ above %.6g"
"""The design's ρ is below what Theorem 2 attains: (ρ, why Newton's method failed, Theorem 2's smallest ρ)."""

INFEASIBLE_THEOREM3 = "ρ = %.6g is infeasible for Theorem 3 (%s): the best error-feedback gain found attains ρ = %.6g"
"""The design's ρ is below what the best stage-3 gain attains: (ρ, objective, what it attains)."""

BOTH_STAGES = "; the smallest ρ both stages meet is %.6g"
"""Added to an infeasibility: the level, to six digits, at which both stages were then designed."""

NO_LEVEL = "; no ρ up to %.6g was found that both stages meet"
"""Added to an infeasibility when the rounds that look for such a level end without one."""

OUTPUT_SET = "Set refused: %s is an output of %s; only its inputs and parameters can be set"
"""A host set an output: (element, unit)."""

FIXED_SET = "Set refused: %s is a fixed parameter; it can be set only before ExitInitializationMode"
"""A host set a fixed parameter after initialization: (element)."""

NOT_A_VALUE = "%s = %g rejected: values must be finite and at most %g in magnitude; %.17g is kept"
"""A Real that is not finite or beyond the largest value (a Discard): (element, value, largest, kept value)."""

NOT_A_CODE = "%s = %d rejected: choose one of %s"
"""An option's code outside its choices: (element, code, the choices)."""

GRID_TOO_FINE = ("the communication grid would have %g steps of h = %g between its events %g and %g; it holds at "
                 "most %d steps between two events")
"""A step h too small for the grid: (steps, h, the two events, the most it holds), on :data:`GRID_FIELDS`."""

GRID_FIELDS = "h, t_obs, T1, Tf"
"""What a grid too fine for its events is refused on (the inputs that make it)."""

FIELD_REASON = "%s: %s"
"""A refusal of input names its field first: (field, reason) — every :class:`~fmu_hinf.core.errors.InputError`."""

REJECTED = "%s = %g rejected: %s"
"""A parameter value an FMU refuses: (parameter, value, why — a field and its reason)."""

AT_LEAST = "must be at least %d%s, got %d"
"""A count below its minimum: (minimum, why there is one — empty or " (...)", the count)."""

SIGNED = "must be %s 0, got %g"
"""A number on the wrong side of 0: (">" or "≥", the number)."""

UNIT_INTERVAL = "must lie in (0, 1), got %g"
"""A probability or a fraction outside (0, 1): (the value)."""

CALIBRATION_SIZE = "must exceed n + 1 = %d so that the residual covariance is invertible, got %d"
"""The detector's calibration for n states: (n + 1, the calibration)."""

RANK_LIMIT = "must be at most n = %d, got %d"
"""A rank asked of n-dimensional samples: (n, the rank)."""

RELEARN_DIFFERENCES = "%d samples give %d differences, fewer than min_rank = %d"
"""A fresh window too short for the rank a re-design needs: (samples, differences, min_rank)."""

GIVEN_GAINS_ADAPTING = "use_given_gains = true rejected: an adapting controller designs its own gains"
"""An adapting controller told to use precomputed gains."""

NATIVE_DETECTOR_LIMIT = ("the native controller keeps at most %d of them, got %d; use the Python-source FMUs for "
                         "more")
"""A calibration, test window or fresh window beyond what a native adapting controller holds: (limit, value)."""

FRESH_RANK = "the fresh window has rank %d < min_rank = %d"
"""A re-design refused because its samples do not span enough directions: (rank, min_rank)."""

CERTIFICATE_FAILED = "the %s certificate failed"
"""A re-design refused because a certificate did not pass: (which: "Theorem 3", ...)."""

CHANGE_ORDER = "change_times[%d] = %g rejected: the changes must come after tN = %g, in increasing order"
"""A reference change out of order: (its index, 1-based, its time, tN)."""

MESSAGES = {"OUTPUT_SET": OUTPUT_SET, "GRID_TOO_FINE": GRID_TOO_FINE, "GRID_FIELDS": GRID_FIELDS,
            "FIXED_SET": FIXED_SET, "NOT_A_VALUE": NOT_A_VALUE, "NOT_A_CODE": NOT_A_CODE,
            "LATE_SAMPLE": LATE_SAMPLE, "NOT_FINITE_OUTPUT": NOT_FINITE_OUTPUT, "STEP_VARIANCE": STEP_VARIANCE,
            "INFEASIBLE_THEOREM2": INFEASIBLE_THEOREM2, "INFEASIBLE_THEOREM3": INFEASIBLE_THEOREM3,
            "BOTH_STAGES": BOTH_STAGES, "NO_LEVEL": NO_LEVEL, "FIELD_REASON": FIELD_REASON, "REJECTED": REJECTED,
            "AT_LEAST": AT_LEAST, "SIGNED": SIGNED, "UNIT_INTERVAL": UNIT_INTERVAL,
            "CALIBRATION_SIZE": CALIBRATION_SIZE, "RANK_LIMIT": RANK_LIMIT,
            "RELEARN_DIFFERENCES": RELEARN_DIFFERENCES, "GIVEN_GAINS_ADAPTING": GIVEN_GAINS_ADAPTING,
            "NATIVE_DETECTOR_LIMIT": NATIVE_DETECTOR_LIMIT, "FRESH_RANK": FRESH_RANK,
            "CERTIFICATE_FAILED": CERTIFICATE_FAILED, "CHANGE_ORDER": CHANGE_ORDER}
"""Every shared message by its C name."""


def c_header() -> str:
    """``messages.h``: every shared message as a C string literal (``MESSAGE_LATE_SAMPLE``), generated."""
    literal = lambda text: '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'  # noqa: E731
    lines = ["/* generated by fmu_hinf.core.messages from its table; do not edit */", "#ifndef MESSAGES_H",
             "#define MESSAGES_H", ""]
    lines += [f"#define MESSAGE_{name} {literal(text)}" for name, text in MESSAGES.items()]
    return "\n".join(lines + ["", "#endif", ""])
