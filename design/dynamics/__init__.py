"""Cosserat-rod dynamics on PyElastica (optional extra: pip install 'voxfab[dynamics]').

The static rod model (design.rod) stays the search's evaluator; these modules are its independent
check (a slow field ramp's steady state must land on the static shape) and, later, the gait
simulation. Background, numerics and measured accuracy: docs/dynamics.md.
"""

from __future__ import annotations

INSTALL_HINT = "pip install 'voxfab[dynamics]'"


class DynamicsUnavailable(ImportError):
    """PyElastica (the optional 'dynamics' extra) is not installed."""


def require_elastica():
    """The ``elastica`` module, or DynamicsUnavailable saying how to install it."""
    try:
        import elastica
    except ImportError as exc:
        raise DynamicsUnavailable(
            f"the Cosserat simulation needs PyElastica (pyelastica >= 1.0): {INSTALL_HINT} ({exc})"
        ) from None
    return elastica


__all__ = ["DynamicsUnavailable", "INSTALL_HINT", "require_elastica"]
