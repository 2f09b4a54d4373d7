"""The calibration plot (PNG): per sample, the measured points and tip against the fitted centreline
(and the starting material's, dashed), so a person sees at a glance whether the fit explains the data."""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.figure import Figure

from design.calibrate import CalibrationResult
from design.calibrate_io import LoadedMeasurements
from design.plots import save_png

MAX_PANELS = 24


def calibration_figure(lm: LoadedMeasurements, result: CalibrationResult) -> Figure:
    """One panel per sample (the first MAX_PANELS), equal axes in mm, root at (0, 0)."""
    samples = lm.samples[:MAX_PANELS]
    cols = min(3, len(samples))
    rows = math.ceil(len(samples) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.6 * rows + 0.8), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.flat[len(samples):]:
        ax.set_visible(False)
    for ax, s, fit in zip(axes.flat, samples, result.per_sample):
        i = s.index
        x0, y0 = result.shapes_start[i].T
        x1, y1 = result.shapes_fit[i].T
        ax.plot(x0, y0, "--", color="0.6", lw=1.2, label=f"start ({lm.start.name})")
        ax.plot(x1, y1, "-", color="tab:blue", lw=1.8, label="fitted")
        if len(s.points):
            ax.errorbar(s.points[:, 0], s.points[:, 1], xerr=s.points_sigma, yerr=s.points_sigma, fmt="o",
                        ms=3.5, color="tab:red", ecolor="tab:red", elinewidth=0.6, label="measured")
        if s.tip is not None:
            ax.plot(*s.tip, "x", ms=9, mew=2, color="k", label="measured tip")
        ax.plot([0, 0], [-0.06 * s.beam.length_mm, 0.06 * s.beam.length_mm], "k-", lw=3)  # the clamp
        g = s.sample.gravity_sign
        grav = "" if not g else (", gravity down" if g < 0 else ", gravity up")
        ax.set_title(f"{s.label}{grav}\nrms {fit.rms_mm:.3f} mm" + ("" if fit.converged else " (NOT converged)"),
                     fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.set_xlabel("x (mm)", fontsize=8)
        ax.set_ylabel("y (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes.flat[0].legend(fontsize=7, loc="best")
    vals = []
    for row in result.table():
        if row["identified"]:
            vals.append(f"{row['key']} = {row['value']:.4g} ± {row['std_error']:.2g}")
        else:
            vals.append(f"{row['key']}: not identified (kept {row['value']:.4g})")
    more = "" if len(lm.samples) <= MAX_PANELS else f"  (first {MAX_PANELS} of {len(lm.samples)} samples)"
    fig.suptitle(f"voxfab calibrate: {lm.path.name}{more}\n" + ";  ".join(vals)
                 + f";  rms {result.rms_mm:.3f} mm", fontsize=10)
    return fig


def save_calibration_plot(lm: LoadedMeasurements, result: CalibrationResult, path: str | Path) -> None:
    """Write the plot atomically (temp file + rename)."""
    save_png(calibration_figure(lm, result), path)


__all__ = ["calibration_figure", "save_calibration_plot"]
