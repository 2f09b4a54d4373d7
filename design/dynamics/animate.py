"""Pictures of a gait: a GIF of the motion (side view, the field beside it) and PNGs of the contact
timeline (paper Fig. 7f style: one row per foot, filled where it is off the ground) and of the body's
trajectory. Every file is written atomically (a temp file in the same folder, then a rename).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from design.fieldprogram import FieldProgram

FOOT_COLOURS = {True: "tab:green", False: "tab:red"}  # touching / lifted


def _atomic(path: str | os.PathLike, write) -> Path:
    """Call write(tmp_path) for a temp file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _frames(n_checks: int, frames: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_checks - 1, max(1, min(frames, n_checks))).round().astype(int))


def _field_axes(ax, program: FieldProgram, t_end: float):
    t = np.linspace(0.0, max(t_end, 1e-9), 400)
    ax.plot(t, program.field_at(t)[0], color="tab:blue", lw=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("B (mT)")
    return ax.axvline(0.0, color="k", lw=0.8)


def _arrow(ax, program: FieldProgram, t: float, at: tuple[float, float], scale: float):
    b, a = program.field_at(t)
    peak = max(program.peak_mT, 1e-9)
    u = float(b) / peak * scale * np.array([np.cos(np.radians(float(a))), np.sin(np.radians(float(a)))])
    return ax.annotate("", xy=(at[0] + u[0], at[1] + u[1]), xytext=at,
                       arrowprops={"arrowstyle": "->", "color": "tab:blue", "lw": 2})  # fmt: skip


def _save_gif(fig, update, n_frames: int, path, fps: int) -> Path:
    from matplotlib.animation import FuncAnimation, PillowWriter

    anim = FuncAnimation(fig, update, frames=n_frames, blit=False)
    out = _atomic(path, lambda tmp: anim.save(tmp, writer=PillowWriter(fps=fps)))
    import matplotlib.pyplot as plt

    plt.close(fig)
    return out


def animate_legged(
    result, program: FieldProgram, path, *, frames: int = 60, fps: int = 15, dpi: int = 60
) -> Path:
    """Side view (X-Y) of the body and legs, feet green on the ground and red off it, the field arrow
    and the field program with a cursor beside it. ``result``: a LeggedResult."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = _frames(result.times_s.size, frames)
    fig, (ax, axf) = plt.subplots(1, 2, figsize=(8, 3.6), dpi=dpi, gridspec_kw={"width_ratios": [1.4, 1]})
    nodes = result.nodes_mm
    xs = np.concatenate([nodes[:, :, 0, :].ravel(), result.body_mm[:, 0]])
    span = (np.nanmin(xs) - 8.0, np.nanmax(xs) + 8.0)
    cursor = _field_axes(axf, program, float(result.times_s[-1]))
    fig.tight_layout()

    def update(i):
        k = idx[i]
        ax.clear()
        ax.axhline(0.0, color="0.4", lw=1)
        ax.set_xlim(*span)
        ax.set_ylim(-2.0, 35.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_title(f"t = {result.times_s[k]:.3f} s")
        if not np.any(np.isnan(result.body_mm[k])):
            c = result.body_mm[k]
            p = np.radians(result.pitch_deg[k])
            h = 0.5 * result.body.length_mm * np.array([np.cos(p), np.sin(p)])
            ax.plot([c[0] - h[0], c[0] + h[0]], [c[1] - h[1], c[1] + h[1]], color="k", lw=4)
        for j in range(nodes.shape[1]):
            ax.plot(nodes[k, j, 0], nodes[k, j, 1], color="tab:orange" if j % 2 else "tab:purple", lw=1.5)
            ax.plot(
                nodes[k, j, 0, -1], nodes[k, j, 1, -1], "o", color=FOOT_COLOURS[bool(result.contact[k, j])]
            )
        _arrow(ax, program, float(result.times_s[k]), (span[0] + 5.0, 30.0), 6.0)
        cursor.set_xdata([result.times_s[k]] * 2)
        return ()

    return _save_gif(fig, update, idx.size, path, fps)


def animate_ground(
    result, program: FieldProgram, path, *, frames: int = 60, fps: int = 15, dpi: int = 60
) -> Path:
    """Side view of the inchworm on the ground (a GroundResult with nodes_mm) beside the field."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if result.nodes_mm is None:
        raise ValueError("animate_ground: the result carries no node positions (nodes_mm)")
    idx = _frames(result.times_s.size, frames)
    nodes = result.nodes_mm
    fig, (ax, axf) = plt.subplots(1, 2, figsize=(8, 3.2), dpi=dpi, gridspec_kw={"width_ratios": [1.4, 1]})
    span = (float(nodes[:, 0].min()) - 5.0, float(nodes[:, 0].max()) + 5.0)
    top = float(nodes[:, 1].max()) + 5.0
    cursor = _field_axes(axf, program, float(result.times_s[-1]))
    fig.tight_layout()

    def update(i):
        k = idx[i]
        ax.clear()
        ax.axhline(0.0, color="0.4", lw=1)
        ax.plot(nodes[k, 0], nodes[k, 1], color="tab:purple", lw=2)
        ax.set_xlim(*span)
        ax.set_ylim(-1.0, top)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_title(f"t = {result.times_s[k]:.3f} s")
        _arrow(ax, program, float(result.times_s[k]), (span[0] + 3.0, top - 3.0), 4.0)
        cursor.set_xdata([result.times_s[k]] * 2)
        return ()

    return _save_gif(fig, update, idx.size, path, fps)


def plot_contact_timeline(result, path, *, dpi: int = 100) -> Path:
    """One row per foot, filled where it is off the ground (Fig. 7f); half-cycle bounds dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.times_s
    fig, ax = plt.subplots(figsize=(7, 0.6 + 0.5 * len(result.leg_names)), dpi=dpi)
    for j in range(len(result.leg_names)):
        ax.fill_between(t, j + 0.1, j + 0.9, where=~result.contact[:, j], step="mid", color="tab:red")
        ax.plot([t[0], t[-1]], [j + 0.5] * 2, color="0.8", lw=0.5)
    for h in result.half_cycles:
        ax.axvline(h.start_s, color="0.5", ls="--", lw=0.8)
    ax.set_yticks(np.arange(len(result.leg_names)) + 0.5, result.leg_names)
    ax.set_ylim(0, len(result.leg_names))
    ax.set_xlabel("t (s)")
    ax.set_title("off the ground (filled)")
    fig.tight_layout()
    out = _atomic(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return out


def plot_trajectory(result, path, *, dpi: int = 100) -> Path:
    """The body's centre x and height, pitch and roll against time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.times_s
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 4.5), dpi=dpi, sharex=True)
    a.plot(t, result.body_mm[:, 0], label="x")
    a.plot(t, result.body_mm[:, 1], label="y (height)")
    a.set_ylabel("mm")
    a.legend(loc="best")
    b.plot(t, result.pitch_deg, label="pitch")
    b.plot(t, result.roll_deg, label="roll")
    b.set_ylabel("deg")
    b.set_xlabel("t (s)")
    b.legend(loc="best")
    fig.tight_layout()
    out = _atomic(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return out


__all__ = ["animate_ground", "animate_legged", "plot_contact_timeline", "plot_trajectory"]
