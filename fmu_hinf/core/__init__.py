"""Core: validated data and the facts every layer shares (no solvers, no FMI, no files).

Errors, input validation, the table of named options, the time grid, the plant and
augmented systems, scenarios, disturbance signals, random streams, and the
Theorem 1 estimators.
"""
