"""The ReferenceTrajectory FMU: its Python-source slave (``slave.py``)."""
