"""Synthetic measurements: the shapes the rod model predicts for a known "true" ink, digitised as a
person would (points along the centreline and the tip) with seeded Gaussian noise. For the tests
and the shipped example (examples/calibration/), never for a real calibration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from design.calibrate import Params, predict
from design.calibrate_io import CalibrationError, Sample, load_sample
from design.materialfile import MaterialFile
from design.validate import SchemaError, from_dict


def synthetic_samples(
    specs: Sequence[dict],
    true: MaterialFile,
    *,
    base: str | Path = ".",
    layer_height_mm: float | None = None,
    noise_mm: float = 0.1,
    points: int = 12,
    seed: int = 0,
    nodes: int = 201,
) -> list[dict]:
    """Sample dicts (a measurements file's ``samples:``) for ``specs`` (each a sample without its
    measured shape: design or beam, field_mT, field_angle_deg, gravity_angle_deg, name), measured on
    the ``true`` ink (layer height ``layer_height_mm``, else each beam's): ``points`` points at equal
    arc length along the centreline plus the tip, each coordinate with N(0, noise_mm) noise. The
    truth is solved on ``nodes`` nodes (finer than a fit's 101), so a fit also sees the mesh error."""
    rng = np.random.default_rng(seed)
    loaded = []
    for i, spec in enumerate(specs):
        try:
            s = from_dict(Sample, {**spec, "tip_mm": [0.0, 0.0]}, "<synthetic>", f"samples[{i}]")
        except SchemaError as exc:
            raise CalibrationError(str(exc)) from None
        loaded.append(load_sample(s, i, Path(base), true, "<synthetic>"))
    xy, conv = predict(loaded, [Params(true.material, layer_height_mm)], nodes)
    if not conv.all():
        raise CalibrationError("synthetic: the rod model did not converge for every sample on the true ink")
    out = []
    for i, spec in enumerate(specs):
        curve = xy[i, 0]
        seg = np.hypot(*np.diff(curve, axis=0).T)
        s_nodes = np.concatenate([[0.0], np.cumsum(seg)])
        s_pts = s_nodes[-1] * np.arange(1, points + 1) / (points + 1)
        pts = np.column_stack([np.interp(s_pts, s_nodes, curve[:, 0]), np.interp(s_pts, s_nodes, curve[:, 1])])
        pts += rng.normal(0.0, noise_mm, pts.shape)
        tip = curve[-1] + rng.normal(0.0, noise_mm, 2)
        out.append({
            **spec,
            "sigma_mm": noise_mm,
            "tip_mm": [round(float(v), 4) for v in tip],
            "points_mm": [[round(float(a), 4), round(float(b), 4)] for a, b in pts],
        })  # fmt: skip
    return out


def with_values(mf: MaterialFile, name: str, *, magnetization_kA_m: float | None = None,
                shear_modulus_kPa: float | None = None, density_kg_m3: float | None = None,
                layer_height_mm: float | None = None) -> MaterialFile:
    """``mf`` with some values changed (M scales its m_calibration too): a "true" ink for synthetic data."""
    import dataclasses

    mat = mf.material
    ch: dict = {}
    if magnetization_kA_m is not None:
        f = magnetization_kA_m / mat.magnetization_kA_m
        ch["magnetization_kA_m"] = magnetization_kA_m
        if mat.m_calibration is not None:
            ch["m_calibration"] = tuple((lv, m * f) for lv, m in mat.m_calibration)
    if shear_modulus_kPa is not None:
        ch["shear_modulus_kPa"] = shear_modulus_kPa
    if density_kg_m3 is not None:
        ch["density_kg_m3"] = density_kg_m3
    h = layer_height_mm if layer_height_mm is not None else mf.layer_height_mm
    if h is not None and not (math.isfinite(h) and h > 0):
        raise ValueError(f"layer_height_mm must be positive, got {h}")
    return dataclasses.replace(mf, name=name, material=dataclasses.replace(mat, **ch), layer_height_mm=h,
                               sources=None, calibration=None)


__all__ = ["synthetic_samples", "with_values"]
