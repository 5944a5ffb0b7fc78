"""The StochasticPlant FMU: its Python-source slave (``slave.py``)."""
