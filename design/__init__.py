"""voxfab design: rod model of a hard-magnetic soft beam, target curves, fitness and search.

Imports nothing from ``fab``.
"""

__version__ = "0.1.0"
