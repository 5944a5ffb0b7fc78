"""Dynamics: the plant step (Euler–Maruyama, Milstein), the exact reference step and the hybrid law.

What an FMU runs at every communication step; the numpy engine runs the same
functions for many paths at once.
"""
