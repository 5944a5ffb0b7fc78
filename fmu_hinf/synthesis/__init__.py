"""Synthesis: Theorems 2 and 3 with their certificates, by the Riccati route and the LMI route.

Generalized Lyapunov solves, Newton's method on the Riccati equations, the
cvxpy LMIs, the certificate checks, the state-feedback (stage 2) and
error-feedback (stage 3) designs, and the pipeline from samples to both gains.
"""
