"""The ExogenousSource FMU: its Python-source slave (``slave.py``)."""
