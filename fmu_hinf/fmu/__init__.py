"""FMU: the four units' interfaces, the Python-source slave base, the bundle and the build.

The variable tables (:mod:`.interface`) are the only source of each FMU's
interface; the slave base (:mod:`.slave`) is the only module that imports
pythonfmu's runtime, and nothing on the host side imports it.
"""
