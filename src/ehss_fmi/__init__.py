"""ehss-fmi: an electro-hydraulic servo system with sliding-mode control as FMI units."""

__version__ = "0.1.0"
