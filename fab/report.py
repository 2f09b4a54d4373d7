"""Report writer: titled sections of text, tables and charts, as one self-contained HTML file (PNGs
embedded as base64) or as Markdown with the PNGs written beside it. Every file is written atomically.

Sections are small dataclasses so other commands can build their own reports from the same parts;
chart helpers return PNG bytes (matplotlib, Agg backend).
"""

from __future__ import annotations

import base64
import html
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from design.fileio import OutputPathError, check_output_path, write_atomic  # noqa: E402
from fab.errors import BadInput  # noqa: E402

if TYPE_CHECKING:
    from fab.profiles import Profile
    from fab.sweep import SweepPoint
    from fab.timing import TimeEstimate

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class Text:
    """A paragraph of plain text (blank lines split paragraphs)."""

    text: str


@dataclass(frozen=True)
class Table:
    title: str
    columns: Sequence[str]
    rows: Sequence[Sequence[object]]


@dataclass(frozen=True)
class Chart:
    """A PNG chart; ``name`` is the file stem it gets beside a Markdown report."""

    title: str
    png: bytes
    name: str
    caption: str = ""


Section = Text | Table | Chart


@dataclass
class Report:
    title: str
    sections: list[Section] = field(default_factory=list)

    def add(self, *sections: Section) -> Report:
        self.sections.extend(sections)
        return self


# --------------------------------------------------------------------------- charts


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def bar_chart(
    labels: Sequence[str],
    values: Sequence[float],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    stacked: dict[str, Sequence[float]] | None = None,
) -> bytes:
    """Bars of ``values`` per label, or stacked bars (one series per key of ``stacked``)."""
    fig, ax = plt.subplots(figsize=(7.5 if stacked else 7.0, 3.8))
    x = range(len(labels))
    if stacked:
        bottom = [0.0] * len(labels)
        for name, series in stacked.items():
            ax.bar(x, series, bottom=bottom, label=name)
            bottom = [b + s for b, s in zip(bottom, series)]
        ax.legend(fontsize=8, bbox_to_anchor=(1.01, 1.0), loc="upper left", frameon=False)
    else:
        ax.bar(x, values, color="#2b6cb0")
    ax.set_xticks(list(x), labels)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def line_chart(
    x: Sequence[float],
    series: dict[str, Sequence[float]],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    logy: bool = False,
    annotate: bool = True,
) -> bytes:
    """One marked line per series against ``x``; values are written beside the points."""
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for name, ys in series.items():
        ax.plot(x, ys, marker="o", label=name)
        if annotate:
            for xi, yi in zip(x, ys):
                ax.annotate(f"{yi:.0f}", (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=8)
    if logy:
        ax.set_yscale("log")
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_xticks(list(x))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    return _png(fig)


# --------------------------------------------------------------------------- writers


def _cell(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", s).strip("-") or "chart"


def render_html(report: Report) -> str:
    e = html.escape
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{e(report.title)}</title>",
        "<style>body{font-family:system-ui,sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem}"
        "table{border-collapse:collapse;margin:1rem 0}td,th{border:1px solid #ccc;padding:.25rem .6rem;"
        "text-align:right}th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}"
        "img{max-width:100%}figcaption{color:#555;font-size:.9rem}</style></head><body>",
        f"<h1>{e(report.title)}</h1>",
    ]
    for s in report.sections:
        if isinstance(s, Text):
            out += [f"<p>{e(p.strip())}</p>" for p in s.text.split("\n\n") if p.strip()]
        elif isinstance(s, Table):
            out.append(f"<h2>{e(s.title)}</h2><table><tr>")
            out.append("".join(f"<th>{e(str(c))}</th>" for c in s.columns) + "</tr>")
            for r in s.rows:
                out.append("<tr>" + "".join(f"<td>{e(_cell(c))}</td>" for c in r) + "</tr>")
            out.append("</table>")
        elif isinstance(s, Chart):
            b64 = base64.b64encode(s.png).decode("ascii")
            out.append(
                f'<h2>{e(s.title)}</h2><figure><img alt="{e(s.title)}" src="data:image/png;base64,{b64}">'
                + (f"<figcaption>{e(s.caption)}</figcaption>" if s.caption else "")
                + "</figure>"
            )
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def render_markdown(report: Report, png_names: dict[int, str]) -> str:
    out = [f"# {report.title}", ""]
    for i, s in enumerate(report.sections):
        if isinstance(s, Text):
            out += [s.text.strip(), ""]
        elif isinstance(s, Table):
            out += [f"## {s.title}", ""]
            out.append("| " + " | ".join(str(c) for c in s.columns) + " |")
            out.append("|" + "|".join("---" for _ in s.columns) + "|")
            out += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in s.rows]
            out.append("")
        elif isinstance(s, Chart):
            out += [f"## {s.title}", "", f"![{s.title}]({png_names[i]})", ""]
            if s.caption:
                out += [s.caption, ""]
    return "\n".join(out)


def write_report(report: Report, path: str | Path) -> list[Path]:
    """Write ``report`` as ``.html`` (self-contained) or ``.md`` (PNGs beside it); returns the files."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".html", ".htm", ".md"):
        raise BadInput(f"--report {path}: the report must end in .html or .md")
    for s in report.sections:
        if isinstance(s, Chart) and not s.png.startswith(PNG_MAGIC):
            raise ValueError(f"chart {s.title!r} is not a PNG")
    charts = [(i, s) for i, s in enumerate(report.sections) if isinstance(s, Chart)]
    names = {i: f"{path.stem}_{_slug(s.name)}.png" for i, s in charts} if suffix == ".md" else {}
    try:  # every file it will write passes the one output check before the first is written
        for p in (path, *(path.with_name(n) for n in names.values())):
            check_output_path(p, "--report")
    except OutputPathError as exc:
        raise BadInput(str(exc)) from None
    written: list[Path] = []
    try:
        if suffix == ".md":
            for i, name in names.items():
                write_atomic(path.with_name(name), report.sections[i].png)
                written.append(path.with_name(name))
            write_atomic(path, render_markdown(report, names))
            return [path, *written]
        write_atomic(path, render_html(report))
        return [path]
    except OSError as exc:
        for p in written:  # no charts left behind without their report
            p.unlink(missing_ok=True)
        raise BadInput(f"--report {path}: cannot write: {exc.strerror or exc}") from None


# --------------------------------------------------------------------------- the print-time report

LABELS = {
    "printing_s": "printing",
    "travel_s": "travel",
    "lifts_s": "lifts (lift/lower)",
    "dwells_s": "dwells",
    "tool_changes_s": "tool changes",
    "operator_s": "operator (ink swaps)",
    "valve_s": "valve switching",
    "overhead_s": "command overhead",
    "sync_delays_s": "sync delays",
}


def breakdown_rows(est: TimeEstimate) -> list[list]:
    """Rows (category, seconds, share) of the time breakdown, the categories that take time, then the total."""
    from fab.timing import format_duration

    total = est.total_s or 1.0
    rows = [[LABELS[k], round(v, 2), f"{100 * v / total:.1f} %"] for k, v in est.breakdown().items() if v > 0]
    rows.append(["total", round(est.total_s, 2), format_duration(est.total_s)])
    return rows


def build_report(job, profile: Profile, est: TimeEstimate, points: list[SweepPoint] | None) -> Report:
    """The print-time report of `voxfab estimate` (and `voxfab run`): breakdown, per layer, the sweep.

    ``job``: anything with ``source`` (shown in the title) and ``designs`` (the first is the sweep's
    beam), e.g. a fab.job.prepare.PreparedJob.
    """
    from fab.timing import format_duration

    rep = Report(f"voxfab print-time estimate: {job.source}")
    rep.add(
        Text(
            f"Profile {profile.name} ({profile.description}). Estimated print time "
            f"{format_duration(est.total_s)} ({est.total_s:.1f} s) over {est.moves} moves; the machine "
            f"comes to rest {est.stops} times for valve, dwell, tool-change and pause ops. Model: trapezoidal "
            f"velocity profiles, junction speeds by {profile.motion.junction} with lookahead, per-axis limits, "
            f"plus dwells, valve switching, tool changes and operator swaps from the profile."
        ),
        Table("Breakdown", ["category", "seconds", "share"], breakdown_rows(est)),
    )
    layers = list(est.by_layer_s)
    stacked = {
        LABELS[c]: [est.by_layer_breakdown_s[k][c] for k in layers]
        for c in est.CATEGORIES
        if any(est.by_layer_breakdown_s[k][c] > 0 for k in layers)
    }
    rep.add(
        Chart(
            "Time per layer",
            bar_chart(
                [("layer " + k) if k != "other" else "other" for k in layers],
                [est.by_layer_s[k] for k in layers],
                title="Estimated time per layer, by category",
                xlabel="layer (provenance); other = start, primes, tool changes, park",
                ylabel="time (s)",
                stacked=stacked,
            ),
            "per_layer",
            "Ops without a layer (start, prime lines, parking) are counted under 'other'.",
        ),
        Table("Per layer", ["layer", "seconds"], [[k, round(v, 2)] for k, v in est.by_layer_s.items()]),
    )
    if points:
        _sweep_sections(rep, job, profile, points)
    return rep


def _sweep_sections(rep: Report, job, profile: Profile, points: list[SweepPoint]) -> None:
    """The sweep's chart and table, and the time-ratio note when there are two lengths or more."""
    from fab.sweep import ratio_note

    xs = [p.voxel_length_mm for p in points]
    rep.add(
        Chart(
            "Print time against voxel length (one design, resampled)",
            line_chart(
                xs,
                {
                    "voxfab layout (merged runs)": [p.estimate.total_s for p in points],
                    "voxel by voxel (naive)": [p.naive.total_s for p in points],
                },
                title="Estimated print time against voxel length",
                xlabel="voxel length (mm)",
                ylabel="print time (s)",
            ),
            "sweep",
            "Levels resampled to each voxel count by nearest sampling (a new voxel takes the level of the "
            "old voxel holding its centre).",
        ),
        Table(
            "Voxel-length resampling (one design's levels; voxfab study voxel-length designs each length)",
            [
                "voxel length (mm)",
                "voxels",
                "time (s)",
                "naive time (s)",
                "filaments",
                "naive filaments",
                "lifts",
            ],
            [
                [
                    p.voxel_length_mm,
                    p.voxels,
                    round(p.estimate.total_s, 1),
                    round(p.naive.total_s, 1),
                    p.filaments,
                    p.naive_filaments,
                    p.lifts,
                ]
                for p in points
            ],
        ),
    )
    if len(points) > 1:
        rep.add(Text(ratio_note(points, job.designs[0], profile)[1]))
