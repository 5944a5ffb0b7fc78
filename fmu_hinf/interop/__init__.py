"""Interoperability: the SSP export, the conformance checks other tools make, and the regression suite."""
