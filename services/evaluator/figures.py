"""Mission figures from data (matplotlib, Agg): the paper's Fig. 4 and the metric series.

A map figure shows, over the workspace (x east to the right, y north up, ticks in metres):
Phi_c in grey (log scale, darker = denser, as in the paper where "dark regions ... correspond
with the true location of rocks"; side by side, one scale for every panel with its colour
bar, so the same grey is the same density), the regions of interest outlined, the path so
far (start and current position marked), the true rocks as red X (drawn over their thin
found-radius circles, 5 m) and the detections as dots, green when they found a rock and
orange when false. The series figure plots every list of ``report["series"]`` over mission
minutes: rock counts as steps with integer ticks and the number of rocks, the ergodic metric
on a log scale (it falls by decades).

Everything is drawn from what the evaluator writes: ``report.json`` (rocks, regions,
detections, path, series, snapshot marks) and one ``<name>.npz`` per snapshot beside it
(Phi_c at that mark). ``python -m services.evaluator.figures <out dir>`` redraws every figure
with the same functions the evaluator calls during the mission. Each figure is written as PNG
and SVG.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LinearSegmentedColormap, LogNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle
from matplotlib.ticker import MaxNLocator

from common.workspace import WORKSPACE

matplotlib.use("Agg")  # headless; nothing here touches pyplot's global state anyway

PATH = "#005ac8"
ROCK = "#dc0000"
CIRCLE = "#000000"
FOUND = "#00aa00"
FALSE = "#ff8c00"
REGION = "#c800c8"
DPI = 100
FORMATS = ("png", "svg")
PANELS = "fig_panels"
SERIES = "fig_series"
FINAL = "fig_final"
#: Grey of the densest Phi_c cell (kept grey so the marks stay visible) and of the emptiest.
GREY_DENSE, GREY_EMPTY = 0.15, 1.0
#: Phi_c's colour map: white (sparse) to dark grey (dense), linear in log Phi_c.
PHI_CMAP = LinearSegmentedColormap.from_list(
    "phi_c", [(GREY_EMPTY,) * 3, (GREY_DENSE,) * 3]
)
#: Series drawn as steps with integer ticks (counts).
COUNTS = ("rocks_found", "rocks_found_strict")

SERIES_LABELS = {
    "rocks_found": "rocks found",
    "rocks_found_strict": "rocks found, strict (one-to-one, of its class, strict radius)",
    "ergodic_metric": "ergodic metric E of the path",
    "imaged_area_m2": "ground imaged within 5 m [m²]",
    "roi_coverage": "region of interest imaged [-]",
}


@dataclass
class FigureData:
    """Everything one map figure shows; positions in world metres."""

    title: str
    size_m: float = WORKSPACE.size_m
    phi: np.ndarray | None = None  # (nx, ny), phi[ix, iy] per docs/conventions.md
    path: Sequence[tuple[float, float]] = ()
    rocks: Sequence[tuple[float, float]] = ()
    radius_m: float = 5.0
    detections: Sequence[tuple[float, float, bool]] = ()  # (x, y, found)
    regions: Sequence[tuple[float, float, float, float]] = ()  # x_min, x_max, y_min, y_max
    lines: list[str] = field(default_factory=list)  # the stats box, inside the axes


def phi_limits(phis: Sequence[np.ndarray | None]) -> tuple[float, float] | None:
    """One log scale for several Phi_c maps: ``(lo, hi)`` of their positive values (values
    below ``hi * 1e-12`` count as that), None without any map."""
    maps = [np.asarray(p, dtype=np.float64) for p in phis if p is not None and np.size(p)]
    if not maps:
        return None
    hi = max(float(p.max()) for p in maps)
    floor = max(hi * 1e-12, 1e-300)
    lo = min(float(np.clip(p, floor, None).min()) for p in maps)
    return lo, max(hi, floor)


def phi_to_grey(phi: np.ndarray, limits: tuple[float, float] | None = None) -> np.ndarray:
    """Phi_c (any positive array, ``phi[ix, iy]``) -> grey levels in [0.15, 1], ``[iy, ix]``.

    Log scale between ``limits`` (default: the map's own min and max); the densest cell is
    darkest (0.15, keeping it grey so marks stay visible), the emptiest white (1).
    """
    lo, hi = limits if limits is not None else phi_limits([phi]) or (1.0, 1.0)
    p = np.log(np.clip(np.asarray(phi, dtype=np.float64), lo, hi))
    span = math.log(hi) - math.log(lo)
    v = (p - math.log(lo)) / span if span > 0 else np.zeros_like(p)
    return (GREY_EMPTY - (GREY_EMPTY - GREY_DENSE) * v).T


# --------------------------------------------------------------------------------------------
# Drawing


def _draw_map(ax: Axes, data: FigureData, limits: tuple[float, float] | None = None) -> None:
    s = data.size_m
    if data.phi is not None:
        ax.imshow(
            phi_to_grey(data.phi, limits),
            cmap="gray",
            vmin=0.0,
            vmax=1.0,
            origin="lower",
            extent=(0.0, s, 0.0, s),
            interpolation="nearest",
        )
    else:
        ax.set_facecolor("#ebebeb")
    for xa, xb, ya, yb in data.regions:
        ax.add_patch(Rectangle((xa, ya), xb - xa, yb - ya, fill=False, ec=REGION, lw=1.8))
    for x, y in data.rocks:  # thin and under everything: they overlap in the regions
        ax.add_patch(Circle((x, y), data.radius_m, fill=False, ec=CIRCLE, lw=0.5, alpha=0.55,
                            zorder=1.5))
    if len(data.path) >= 2:
        xs, ys = zip(*data.path, strict=True)
        ax.plot(xs, ys, color=PATH, lw=1.6, solid_joinstyle="round", zorder=3)
    if data.path:
        (x0, y0), (x1, y1) = data.path[0], data.path[-1]
        ax.plot([x0], [y0], "o", ms=9, mfc="white", mec=PATH, mew=2, zorder=3)
        ax.plot([x1], [y1], "o", ms=9, mfc=PATH, mec=PATH, zorder=3)
    if data.rocks:  # over the circles and the path, with a white halo
        rx, ry = zip(*data.rocks, strict=True)
        ax.plot(rx, ry, "x", ms=8, mew=2, color=ROCK, ls="none", zorder=5,
                path_effects=[patheffects.Stroke(linewidth=3.5, foreground="white"),
                              patheffects.Normal()])
    for found in (True, False):
        pts = [(x, y) for x, y, f in data.detections if f is found]
        if pts:
            dx, dy = zip(*pts, strict=True)
            ax.plot(
                dx,
                dy,
                "o",
                ms=6,
                mfc=FOUND if found else FALSE,
                mec="#141414",
                mew=0.8,
                ls="none",
                zorder=6,
            )
    if data.lines:  # the stats box, inside the axes at the top left
        ax.text(0.02, 0.98, "\n".join(data.lines), transform=ax.transAxes, fontsize=9,
                va="top", zorder=7, bbox={"fc": "white", "ec": "none", "alpha": 0.8})
    ax.set_xlim(0.0, s)
    ax.set_ylim(0.0, s)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(data.title, fontsize=10, loc="left")


def _legend_handles() -> list[Any]:
    return [
        Line2D([], [], color=PATH, lw=1.6, label="path"),
        Line2D([], [], marker="o", ms=8, mfc="white", mec=PATH, mew=2, ls="none", label="start"),
        Line2D([], [], marker="o", ms=8, mfc=PATH, mec=PATH, ls="none", label="now"),
        Line2D([], [], marker="x", ms=8, mew=2, color=ROCK, ls="none", label="true rock"),
        Line2D([], [], marker="o", ms=12, mfc="none", mec=CIRCLE, mew=0.5, ls="none",
               label="found radius"),
        Line2D(
            [], [], marker="o", ms=6, mfc=FOUND, mec="#141414", ls="none", label="detection: found"
        ),
        Line2D(
            [], [], marker="o", ms=6, mfc=FALSE, mec="#141414", ls="none", label="detection: false"
        ),
        Patch(fill=False, ec=REGION, lw=1.8, label="region of interest"),
    ]


def _new_figure(width_px: float, height_px: float) -> Figure:
    fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def render(data: FigureData, px: int = 640) -> Figure:
    """One map figure; the plot area is about ``px`` x ``px`` [px] at 100 dpi."""
    return render_panels([data], px)


def render_panels(panels: Sequence[FigureData], px: int = 640) -> Figure:
    """Map figures side by side (as Fig. 4's 30 / 60 / 90 min) on one Phi_c scale, its colour
    bar and one legend at the right."""
    n = max(1, len(panels))
    left, gap, right, bottom, top = 70.0, 80.0, 330.0, 55.0, 40.0
    w = left + n * px + (n - 1) * gap + right
    h = bottom + px + top
    fig = _new_figure(w, h)
    limits = phi_limits([d.phi for d in panels])
    for k, data in enumerate(panels):
        ax = fig.add_axes(((left + k * (px + gap)) / w, bottom / h, px / w, px / h))
        _draw_map(ax, data, limits)
    legend_x = w - right + 20.0
    if limits is not None:
        cax = fig.add_axes(((w - right + 20.0) / w, bottom / h, 16.0 / w, px / h))
        bar = fig.colorbar(ScalarMappable(norm=LogNorm(*limits), cmap=PHI_CMAP), cax=cax)
        bar.set_label("Phi_c (log scale; dark = dense)", fontsize=9)
        bar.ax.tick_params(labelsize=8)
        legend_x += 90.0
    fig.legend(
        handles=_legend_handles(),
        loc="upper left",
        frameon=False,
        fontsize=9,
        bbox_to_anchor=(legend_x / w, (bottom + px) / h),
    )
    return fig


def render_series(
    series: Mapping[str, Any], title: str = "", rocks_total: int | None = None
) -> Figure:
    """Every list in ``series`` (a dict of lists: one line each) against ``t_s`` in minutes;
    the counts (`COUNTS`) as steps with integer ticks and a line at ``rocks_total`` (the
    number of rocks), the ergodic metric on a log scale."""
    t_min = np.asarray(series.get("t_s", []), dtype=float) / 60.0
    keys = [k for k in series if k != "t_s"]
    cols = 2 if len(keys) > 1 else 1
    rows = max(1, math.ceil(len(keys) / cols))
    fig = _new_figure(520 * cols, 330 * rows + 40)
    for k, key in enumerate(keys):
        ax = fig.add_subplot(rows, cols, k + 1)
        value = series[key]
        lines = value.items() if isinstance(value, Mapping) else [(None, value)]
        for name, ys in lines:
            y = np.array([np.nan if v is None else v for v in ys], dtype=float)
            if key in COUNTS:  # a count changes at a detection and holds: a step, not a slope
                ax.step(t_min[: len(y)], y, where="post", lw=1.4, label=name)
            else:
                ax.plot(t_min[: len(y)], y, marker=".", ms=3, lw=1.4, label=name)
            if key == "ergodic_metric" and np.nanmin(y, initial=np.inf) > 0.0:
                ax.set_yscale("log")
        if key in COUNTS:
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            if rocks_total:
                ax.axhline(rocks_total, color=ROCK, lw=1.0, ls="--",
                           label=f"{rocks_total} rocks")
                ax.set_ylim(0.0, rocks_total * 1.08)
                ax.legend(fontsize=8, frameon=False, loc="lower right")
        if isinstance(value, Mapping) and value:
            ax.legend(fontsize=8, frameon=False)
        ax.set_title(SERIES_LABELS.get(key, key), fontsize=10)
        ax.set_xlabel("mission time [min]")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def save(fig: Figure, out: str | Path, stem: str) -> list[Path]:
    """Write ``<out>/<stem>.png`` and ``.svg`` (directories created); returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in FORMATS:
        path = out / f"{stem}.{fmt}"
        fig.savefig(path, format=fmt, dpi=DPI)
        paths.append(path)
    return paths


# --------------------------------------------------------------------------------------------
# From data: the report's view of the mission and the Phi_c snapshots


def figure_name(minute: float) -> str:
    """``30`` -> ``fig_030min``; ``7.5`` -> ``fig_007.5min``."""
    return f"fig_{minute:03.0f}min" if float(minute).is_integer() else f"fig_{minute:05.1f}min"


@dataclass
class Snapshot:
    """Phi_c as it stood when mission time crossed a figure mark (or at the end)."""

    name: str
    minute: float
    t_s: float
    phi: np.ndarray | None
    phi_version: int | None

    def entry(self) -> dict[str, Any]:
        """The report's record of it (its Phi_c is in ``<name>.npz``)."""
        return {
            "name": self.name,
            "minute": self.minute,
            "t_s": self.t_s,
            "data": f"{self.name}.npz",
        }


def save_snapshot(
    out: str | Path, name: str, t_s: float, phi: np.ndarray | None, phi_version: int | None
) -> Path:
    """Phi_c at a figure mark as ``<out>/<name>.npz`` (``phi`` absent when unavailable)."""
    path = Path(out) / f"{name}.npz"
    arrays: dict[str, Any] = {"t_s": np.float64(t_s)}
    if phi is not None:
        arrays["phi"] = np.asarray(phi, dtype=np.float64)
        arrays["phi_version"] = np.int64(-1 if phi_version is None else phi_version)
    np.savez_compressed(path, **arrays)
    return path


def load_snapshot(path: str | Path) -> tuple[np.ndarray | None, int | None]:
    """``(phi, phi_version)`` of a snapshot file; ``(None, None)`` if it has no Phi_c."""
    with np.load(path, allow_pickle=False) as z:
        if "phi" not in z:
            return None, None
        version = int(z["phi_version"])
        return np.array(z["phi"]), (None if version < 0 else version)


def path_until(path: Mapping[str, Sequence[float]], t_s: float) -> list[tuple[float, float]]:
    """The report's path (``{"t_s", "x", "y"}``) up to mission time ``t_s``, ending at the
    position interpolated at ``t_s`` when the path goes on past it [m]."""
    ts, xs, ys = path.get("t_s", []), path.get("x", []), path.get("y", [])
    k = int(np.searchsorted(np.asarray(ts, dtype=float), t_s, side="right"))
    pts = list(zip(xs[:k], ys[:k], strict=True))
    if 0 < k < len(ts) and ts[k - 1] < t_s:
        pts.append((float(np.interp(t_s, ts, xs)), float(np.interp(t_s, ts, ys))))
    return pts


def path_length_until(view: Mapping[str, Any], t_s: float) -> float:
    """The distance driven by mission time ``t_s`` [m], as the report measures it: the
    odometry integrated over every sample (``path.s_m``, interpolated), the report's
    ``path_length_m`` from the last sample on. Summing the report's path instead, which keeps
    samples 0.5 m apart, cuts the corners (fig_final said 708.8 m where report.json says
    709.8 m; issue 30); a report without ``s_m`` falls back to that sum."""
    path = view.get("path", {})
    ts = np.asarray(path.get("t_s", []), dtype=float)
    total = view.get("path_length_m")
    if total is not None and ts.size and t_s >= ts[-1]:
        return float(total)
    if "s_m" in path and ts.size:
        return float(np.interp(t_s, ts, np.asarray(path["s_m"], dtype=float)))
    return sum(math.dist(a, b) for a, b in itertools.pairwise(path_until(path, t_s)))


def figure_data(
    view: Mapping[str, Any],
    t_s: float,
    minute: float,
    phi: np.ndarray | None,
    phi_version: int | None,
) -> FigureData:
    """The map figure at mission time ``t_s`` [s] from a report (or the evaluator's live view
    with the same keys: method, seed, size_m, found_radius_m, rocks, regions, detections,
    path)."""
    rocks = view.get("rocks", [])
    dets = [d for d in view.get("detections", []) if d["time_s"] <= t_s and d["x"] is not None]
    found = sum(
        1 for r in rocks if r.get("first_found_s") is not None and r["first_found_s"] <= t_s
    )
    false = sum(1 for d in dets if d["status"] == "false")
    path = path_until(view.get("path", {}), t_s)
    length = path_length_until(view, t_s)
    total = len(rocks)
    return FigureData(
        title=f"t = {minute:.3g} min   {view.get('method')}   seed {view.get('seed')}",
        size_m=float(view.get("size_m", WORKSPACE.size_m)),
        phi=phi,
        path=path,
        rocks=[(r["x"], r["y"]) for r in rocks],
        radius_m=float(view.get("found_radius_m", 5.0)),
        detections=[(d["x"], d["y"], d["status"] == "found") for d in dets],
        regions=[(r["x_min"], r["x_max"], r["y_min"], r["y_max"]) for r in view.get("regions", [])],
        lines=[
            f"found {found}/{total} ({100.0 * found / total:.0f} %)" if total else "no rocks",
            f"false detections {false}",
            f"path {length:.1f} m",
            f"Phi_c v{phi_version}" if phi is not None else "Phi_c unavailable",
        ],
    )


def panel_marks(snapshots: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The snapshots of the side-by-side figure: the marks, and the final one when it comes
    more than a minute after the last mark (a mission that ended at 90 min shows 30/60/90)."""
    marks = [s for s in snapshots if s["name"] != FINAL]
    final = [s for s in snapshots if s["name"] == FINAL]
    last = max((s["t_s"] for s in marks), default=None)
    if final and (last is None or final[0]["t_s"] - last > 60.0):
        marks += final
    return marks


def draw_snapshot(
    view: Mapping[str, Any], snap: Mapping[str, Any], out: str | Path, px: int = 640
) -> list[str]:
    """Draw one snapshot's map figure from ``<out>/<name>.npz``; returns the file names."""
    out = Path(out)
    phi, version = load_snapshot(out / f"{snap['name']}.npz")
    fig = render(figure_data(view, snap["t_s"], snap["minute"], phi, version), px)
    return [p.name for p in save(fig, out, snap["name"])]


def draw_all(
    report: Mapping[str, Any], out: str | Path, px: int = 640, skip: Sequence[str] = ()
) -> list[str]:
    """Every figure of a report: one per snapshot (except those named in ``skip``), the panels
    and the series; returns the names of the files written."""
    out = Path(out)
    snaps = report.get("snapshots", [])
    written: list[str] = []
    for snap in snaps:
        if snap["name"] not in skip:
            written += draw_snapshot(report, snap, out, px)
    marks = panel_marks(snaps)
    if marks:
        panels = []
        for snap in marks:
            phi, version = load_snapshot(out / f"{snap['name']}.npz")
            panels.append(figure_data(report, snap["t_s"], snap["minute"], phi, version))
        written += [p.name for p in save(render_panels(panels, px), out, PANELS)]
    if report.get("series"):
        title = f"{report.get('method')}   seed {report.get('seed')}"
        rocks = len(report.get("rocks", [])) or None
        fig = render_series(report["series"], title, rocks)
        written += [p.name for p in save(fig, out, SERIES)]
    return written


def redraw(out: str | Path, px: int = 640) -> list[str]:
    """Redraw every figure of a finished run from ``<out>/report.json`` and its snapshots."""
    report = json.loads((Path(out) / "report.json").read_text())
    return draw_all(report, out, px)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m services.evaluator.figures",
        description="Redraw a run's figures (PNG and SVG) from its report.json and snapshots.",
    )
    parser.add_argument("out", type=Path, help="the run's output directory")
    parser.add_argument("--px", type=int, default=640, help="side of a map plot [px]")
    args = parser.parse_args(argv)
    try:
        names = redraw(args.out, args.px)
    except (OSError, ValueError, KeyError) as exc:
        print(f"cannot redraw {args.out}: {exc}", file=sys.stderr)
        return 1
    print("\n".join(str(args.out / n) for n in names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
