"""Without the optional extra, the dynamics say how to install it (one clear ImportError)."""

from __future__ import annotations

import sys

import pytest

from design.dynamics import INSTALL_HINT, DynamicsUnavailable, require_elastica


def test_missing_pyelastica_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "elastica", None)  # import elastica now raises ImportError
    with pytest.raises(DynamicsUnavailable) as exc:
        require_elastica()
    assert INSTALL_HINT in str(exc.value) and "pip install 'voxfab[dynamics]'" in str(exc.value)
    assert isinstance(exc.value, ImportError)


def test_cantilever_module_refuses_to_import_without_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "elastica", None)
    for name in ("design.dynamics.cantilever", "design.dynamics.magnetic"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    with pytest.raises(DynamicsUnavailable, match="voxfab\\[dynamics\\]"):
        import design.dynamics.cantilever  # noqa: F401
