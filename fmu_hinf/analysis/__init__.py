"""Analysis: executors of the closed loop and what they measure.

The closed-loop description of a designed controller, the numpy engine (the
reference executor), the compiled Monte Carlo kernel, Monte Carlo statistics,
exact moments of the continuous loop and of the discrete scheme, and one
evaluator of the stage integrals and of (★).
"""
