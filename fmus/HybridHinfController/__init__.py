"""The HybridHinfController FMU: its Python-source slave (``slave.py``)."""
