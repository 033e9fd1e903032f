"""Physics and control core: pure Python, standard library only.

Bundled into every FMU; uses relative imports only, so that each FMU can carry its
own copy under its own package name (see docs/architecture.md).
"""
