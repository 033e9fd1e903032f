"""Electro-hydraulic servo system FMUs and co-simulation master."""

__version__ = "0.1.0"
