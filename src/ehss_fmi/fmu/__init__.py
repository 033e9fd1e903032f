"""FMI 2.0 co-simulation units: PythonFMU slaves (:mod:`.facades`) and their builder (:mod:`.build`).

Importing this package imports neither; :mod:`.facades` is bundled into every FMU.
"""
