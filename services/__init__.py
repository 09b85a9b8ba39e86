"""Abstand core: surface loading, sampling, exact distances, statistics, presets.

Nothing in this package imports the web or queue layers (``api/``, ``worker/``).
"""

__version__ = "0.1.0"
