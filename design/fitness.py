"""Fitness: how far a predicted centreline is from the target, as an RMS distance normalised by L.

Two ways to pair points (``mode``):

- ``arc_length`` (the target's length is within 1 % of the beam's, e.g. every paper target): the node
  at arc length s is compared with the target point at the same fraction s/L of the target's length,
  f = sqrt( (1/L) * integral_0^L |p(s) - t(s)|^2 ds ) / L  (trapezoid rule over the rod's nodes);
- ``closest_point`` (any other curve): the symmetric closest-point RMS,
  f = sqrt( (a^2 + b^2) / 2 ) / L, with a = RMS over the prediction of the distance to the nearest point
  of the target polyline and b the same from the target to the prediction (so neither a beam that
  covers only part of the target nor one that overshoots it scores zero).

Both are 0 for a perfect match. A converged shape scores at most 2 in ``arc_length`` mode (both curves
start at the root and are about L long) and at most 1 + T/L in ``closest_point`` mode (T the target's
length); targets longer than ``targets.MAX_LENGTH_RATIO`` (8) beam lengths are refused, so a real
fitness stays below 9. A design the rod model did not converge for gets ``NONCONVERGED_FITNESS`` =
10.0: larger than any real fitness, so it is never the best, and finite, so statistics and JSON stay
well defined. Predictions are compared relative to their root node (node
0 moved to (0, 0)), which matters for the inchworm half model whose foot sits on the ground line.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from design.targets import LENGTH_TOLERANCE, Target

NONCONVERGED_FITNESS = 10.0
FitnessMode = Literal["auto", "arc_length", "closest_point"]
_CHUNK_ELEMENTS = 1_000_000  # bound on temporary array size in the closest-point search


def choose_mode(target: Target, beam_length_mm: float, mode: FitnessMode = "auto") -> str:
    """``arc_length`` when the target's length matches the beam's within 1 %, else ``closest_point``."""
    if mode != "auto":
        if mode not in ("arc_length", "closest_point"):
            raise ValueError(f"fitness mode must be auto, arc_length or closest_point, got {mode!r}")
        return mode
    rel = abs(target.length_mm - beam_length_mm) / beam_length_mm
    return "arc_length" if rel <= LENGTH_TOLERANCE else "closest_point"


def _trapezoid_weights(s: np.ndarray) -> np.ndarray:
    """Weights w (.., N) with sum(w * f) = trapezoid integral of f over s, normalised to sum 1."""
    ds = np.diff(s, axis=-1)
    w = np.zeros_like(s)
    w[..., :-1] += 0.5 * ds
    w[..., 1:] += 0.5 * ds
    total = w.sum(axis=-1, keepdims=True)
    return w / np.where(total > 0, total, 1.0)


def _arc(points: np.ndarray) -> np.ndarray:
    """Cumulative chord length along (.., N, 2) polylines."""
    seg = np.linalg.norm(np.diff(points, axis=-2), axis=-1)
    return np.concatenate([np.zeros(seg.shape[:-1] + (1,)), np.cumsum(seg, axis=-1)], axis=-1)


def point_to_polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance (.., Q) from each point (.., Q, 2) to the nearest point of a polyline (.., K, 2)."""
    a = polyline[..., :-1, :][..., None, :, :]  # (.., 1, K-1, 2)
    d = np.diff(polyline, axis=-2)[..., None, :, :]
    p = points[..., :, None, :]  # (.., Q, 1, 2)
    dd = np.sum(d * d, axis=-1)
    t = np.sum((p - a) * d, axis=-1) / np.where(dd > 0, dd, 1.0)
    t = np.clip(t, 0.0, 1.0)
    c = a + t[..., None] * d
    return np.min(np.linalg.norm(p - c, axis=-1), axis=-1)


def fitness_from_points(
    target: Target,
    pred_mm: np.ndarray,
    beam_length_mm: float,
    converged: np.ndarray | None = None,
    mode: FitnessMode = "auto",
) -> np.ndarray:
    """Fitness (P,) of predicted centrelines ``pred_mm`` (P, N, 2) in mm against ``target``."""
    pred = np.asarray(pred_mm, dtype=float)
    if pred.ndim == 2:
        pred = pred[None]
    P = pred.shape[0]
    conv = np.ones(P, bool) if converged is None else np.asarray(converged, bool).reshape(P)
    pred = pred - pred[:, :1, :]
    finite = np.all(np.isfinite(pred), axis=(1, 2))
    ok = conv & finite
    safe = np.where(ok[:, None, None], pred, 0.0)
    L = float(beam_length_mm)
    use = choose_mode(target, L, mode)
    if use == "arc_length":
        s = _arc(safe)
        total = s[:, -1:]
        frac = s / np.where(total > 0, total, 1.0)
        tpts = target.at_arc_length(frac.ravel() * target.length_mm).reshape(safe.shape)
        d2 = np.sum((safe - tpts) ** 2, axis=-1)
        w = _trapezoid_weights(s)
        f = np.sqrt(np.sum(w * d2, axis=-1)) / L
    else:
        tp = target.points_mm()
        wt = _trapezoid_weights(target.s_mm)
        f = np.empty(P)
        N, K = safe.shape[1], len(tp)
        chunk = max(1, _CHUNK_ELEMENTS // max(1, N * K))
        for i in range(0, P, chunk):
            blk = safe[i : i + chunk]
            a = point_to_polyline_distance(blk, tp[None].repeat(len(blk), axis=0))  # (B, N)
            b = point_to_polyline_distance(tp[None].repeat(len(blk), axis=0), blk)  # (B, K)
            wa = _trapezoid_weights(_arc(blk))
            ra2 = np.sum(wa * a**2, axis=-1)
            rb2 = np.sum(wt[None] * b**2, axis=-1)
            f[i : i + chunk] = np.sqrt(0.5 * (ra2 + rb2)) / L
    return np.where(ok & np.isfinite(f), f, NONCONVERGED_FITNESS)


def fitness(
    target: Target,
    x_m: np.ndarray,
    y_m: np.ndarray,
    converged: np.ndarray,
    beam_length_mm: float,
    mode: FitnessMode = "auto",
) -> np.ndarray:
    """Batched fitness (P,) of rod-model centrelines (metres, (P, N) each) against ``target``."""
    x = np.atleast_2d(np.asarray(x_m, dtype=float))
    y = np.atleast_2d(np.asarray(y_m, dtype=float))
    pts = np.stack([x, y], axis=-1) * 1e3
    return fitness_from_points(target, pts, beam_length_mm, converged, mode)


__all__ = [
    "NONCONVERGED_FITNESS",
    "choose_mode",
    "fitness",
    "fitness_from_points",
    "point_to_polyline_distance",
]
