"""How cost grows (issue 18): the coarse plan against T and K, and Phi_c's grid for a larger area.

``python -m deploy.bench scaling`` measures, on maps like the paper's (the uniform prior with
two regions scaled by 50 plus detection spikes, `planners.add_spikes`), from seeded starts:

- ``horizon``: `CoarsePlanner.plan` (cold) and ``replan`` (warm, one step later) p50 [ms] for
  T in {24, 48, 96, 192} at K = 10, and the one-time build of the NLP [s];
- ``modes``: the same for K in {5, 10, 20} at T = 48;
- ``grid``: Phi_c of 100 x 100, 200 x 200 and 400 x 400 cells of 1 m over a 100, 200 and
  400 m workspace: the coarse plan (T = 48, K = 10), phi_k (`map_coefficients`) and the map
  server's detection update (`CoarseMap.apply_detection`).

Ratios compare the growth with linear growth in the quantity that grows (T; K^2 modes; cells
for the map update, none for the plan: the map enters the NLP only through phi_k): e.g.
``coarse_cold_T192_over_T48`` <= 4 means no worse than linear in T. A plot of the three
curves is written next to the JSON (``--plot FILE``, default ``runs/bench/scaling.png``).
``--quick``: one map, two starts.

``--missions 30,90,270,540``: also whole bl-eto missions (seed 0, `mission.run_mission`) of
those mission minutes, one after the other: wall time and peak RSS per process against the
mission's length (issue 18: memory flat, wall time linear), plotted to ``<plot>-missions.png``.
A 540-minute mission takes ~7 min of wall time here; it is not part of ``all``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from deploy.benchmarks.planners import add_spikes
from deploy.benchmarks.report import ratio, report

REPO = Path(__file__).resolve().parents[2]
HORIZONS = (24, 48, 96, 192)
MODES = (5, 10, 20)
GRIDS = (100, 200, 400)


def prior(n: int) -> np.ndarray:
    """Uniform Phi_c with two regions scaled by 50 at the paper's relative places [-]."""
    phi = np.ones((n, n))
    phi[15 * n // 100 : 35 * n // 100, 55 * n // 100 : 80 * n // 100] *= 50.0
    phi[60 * n // 100 : 85 * n // 100, 15 * n // 100 : 40 * n // 100] *= 50.0
    return phi


def _cases(n: int, quick: bool, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    base = prior(n)
    maps = [base] if quick else [base, add_spikes(base, rng, 4, 1.0), add_spikes(base, rng, 6, 0.5)]
    size = float(n)  # 1 m cells
    starts = [
        np.array([rng.uniform(0.1, 0.9) * size, rng.uniform(0.1, 0.9) * size,
                  rng.uniform(-np.pi, np.pi)])
        for _ in range(2 if quick else 3)
    ]
    return [(phi, s) for phi in maps for s in starts]


def coarse_point(horizon: int, modes: int, grid: int, quick: bool) -> dict[str, float]:
    """Build, cold and warm p50 of the coarse planner at one (T, K, grid)."""
    from services.coarse_planner.planner import CoarsePlanner, CoarsePlannerConfig

    cfg = CoarsePlannerConfig(
        horizon=horizon, n_modes=modes, workspace_m=(float(grid), float(grid)),
        map_shape=(grid, grid),
    )
    t0 = time.perf_counter()
    planner = CoarsePlanner(cfg)
    build_s = time.perf_counter() - t0
    cold, warm, metric, iters = [], [], [], []
    for phi, start in _cases(grid, quick):
        plan = planner.plan(phi, start)
        cold.append(plan.solve_ms)
        iters.append(plan.iterations)
        metric.append(plan.ergodic_metric)
        warm.append(planner.replan(phi, plan.states[1], steps_executed=1).solve_ms)
    return {"build_s": build_s, "cold_ms_p50": float(np.median(cold)),
            "warm_ms_p50": float(np.median(warm)), "ergodic_metric": float(np.mean(metric)),
            "cold_iterations_mean": float(np.mean(iters)),
            "cold_ms_per_iteration": float(np.sum(cold) / max(1, np.sum(iters)))}


def map_point(grid: int, repeats: int) -> dict[str, float]:
    """phi_k and a detection update of the map server at one grid [ms]."""
    from common.ergodic import Basis, map_coefficients
    from services.map_server.maps import CoarseMap, MapConfig

    basis = Basis.for_box((1.0, 1.0), 10)
    phi = prior(grid)
    ms = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        map_coefficients(basis, phi)
        ms.append((time.perf_counter() - t0) * 1e3)
    cmap = CoarseMap(MapConfig(size_m=float(grid), n_cells=grid))
    rng = np.random.default_rng(1)
    det = []
    for _ in range(repeats):
        x, y = rng.uniform(0.1, 0.9, 2) * grid
        t0 = time.perf_counter()
        cmap.apply_detection(float(x), float(y), "igneous")
        det.append((time.perf_counter() - t0) * 1e3)
    return {"phi_k_ms_p50": float(np.median(ms)), "detection_update_ms_p50": float(np.median(det))}


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    d = result["details"]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), constrained_layout=True)
    for ax, key, xs, xlabel in (
        (axes[0], "horizon", HORIZONS, "horizon T [steps] (K = 10)"),
        (axes[1], "modes", MODES, "modes per axis K (T = 48)"),
        (axes[2], "grid", GRIDS, "Phi_c cells per side (1 m cells; T = 48, K = 10)"),
    ):
        pts = [d[key][str(x)] for x in xs]
        ax.loglog(xs, [p["cold_ms_p50"] for p in pts], "o-", label="coarse cold")
        ax.loglog(xs, [p["warm_ms_p50"] for p in pts], "s-", label="coarse warm")
        if key == "grid":
            ax.loglog(xs, [p["detection_update_ms_p50"] for p in pts], "^-", label="map update")
            ax.loglog(xs, [p["phi_k_ms_p50"] for p in pts], "v-", label="phi_k")
        lin = np.asarray(xs, float) / xs[0] * pts[0]["cold_ms_p50"]
        ax.loglog(xs, lin, "k:", label="linear from the first")
        ax.set_xticks(xs, [str(x) for x in xs])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(xlabel)
        ax.set_ylabel("p50 [ms]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"How cost grows ({result['details']['date']})", fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def mission_points(minutes: list[float]) -> dict[str, dict[str, Any]]:
    """Wall time, images and peak RSS of bl-eto missions of each length [mission minutes]."""
    from deploy.benchmarks.mission import run_mission

    out = {}
    for m in minutes:
        print(f"bench scaling: a {m:g}-minute mission ...", file=sys.stderr, flush=True)
        r = run_mission("bl-eto", 0, m)
        if "error" in r:
            raise RuntimeError(f"{m:g}-minute mission failed: {r['error']}")
        out[f"{m:g}"] = {
            "mission_wall_s": r["mission_wall_s"], "run_wall_s": r["run_wall_s"],
            "images": r["images"], "path_length_m": r["path_length_m"],
            "rocks_found": r["rocks_found"], "rocks_total": r["rocks_total"],
            "peak_rss_mb": r["peak_rss_mb"], "peak_rss_mb_total": sum(r["peak_rss_mb"].values()),
            "wall_s_per_mission_minute": r["mission_wall_s"] / m,
        }
    return out


def plot_missions(points: dict[str, dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = [float(k) for k in points]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    walls = [p["mission_wall_s"] for p in points.values()]
    axes[0].plot(xs, walls, "o-", label="mission wall")
    axes[0].plot(xs, [walls[0] / xs[0] * x for x in xs], "k:", label="linear from the first")
    axes[0].set_xlabel("mission length [mission minutes]")
    axes[0].set_ylabel("wall [s]")
    names = sorted({n for p in points.values() for n in p["peak_rss_mb"]})
    for n in names:
        axes[1].plot(xs, [p["peak_rss_mb"].get(n, np.nan) for p in points.values()], "o-",
                     label=n)
    axes[1].set_xlabel("mission length [mission minutes]")
    axes[1].set_ylabel("peak RSS [MB]")
    axes[1].legend(fontsize=6, ncol=2)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m deploy.bench scaling")
    parser.add_argument("--quick", action="store_true", help="one map, two starts per point")
    parser.add_argument("--plot", type=Path, default=REPO / "runs" / "bench" / "scaling.png")
    parser.add_argument("--missions", help="comma-separated mission minutes, e.g. 30,90,270,540")
    parser.add_argument("--only-missions", action="store_true", help="skip the planner points")
    args = parser.parse_args(argv or [])
    details: dict[str, Any] = {"date": time.strftime("%Y-%m-%d", time.gmtime()),
                               "horizon": {}, "modes": {}, "grid": {}}
    if args.only_missions:
        if not args.missions:
            parser.error("--only-missions needs --missions")
        return _missions(args, details, {}, {})
    for t in HORIZONS:
        print(f"bench scaling: T = {t} ...", file=sys.stderr, flush=True)
        details["horizon"][str(t)] = coarse_point(t, 10, 100, args.quick)
    for k in MODES:
        print(f"bench scaling: K = {k} ...", file=sys.stderr, flush=True)
        details["modes"][str(k)] = (
            details["horizon"]["48"] if k == 10 else coarse_point(48, k, 100, args.quick)
        )
    for n in GRIDS:
        print(f"bench scaling: grid {n} ...", file=sys.stderr, flush=True)
        point = details["horizon"]["48"] if n == 100 else coarse_point(48, 10, n, args.quick)
        details["grid"][str(n)] = point | map_point(n, 5 if args.quick else 20)
    h, k, g = details["horizon"], details["modes"], details["grid"]
    figures = {f"coarse_cold_ms_T{t}": h[str(t)]["cold_ms_p50"] for t in HORIZONS}
    figures |= {f"coarse_cold_ms_K{m}": k[str(m)]["cold_ms_p50"] for m in MODES}
    figures |= {f"coarse_cold_ms_grid{n}": g[str(n)]["cold_ms_p50"] for n in GRIDS}
    figures |= {f"detection_update_ms_grid{n}": g[str(n)]["detection_update_ms_p50"]
                for n in GRIDS}
    ratios = {
        "coarse_cold_T192_over_T48": ratio(h["192"]["cold_ms_p50"], h["48"]["cold_ms_p50"],
                                           "<= 4.0"),
        "coarse_warm_T192_over_T48": ratio(h["192"]["warm_ms_p50"], h["48"]["warm_ms_p50"],
                                           "<= 4.0"),
        "coarse_cold_K20_over_K10": ratio(k["20"]["cold_ms_p50"], k["10"]["cold_ms_p50"],
                                          "<= 4.0"),
        "coarse_cold_grid400_over_grid100": ratio(g["400"]["cold_ms_p50"],
                                                  g["100"]["cold_ms_p50"], "<= 1.5"),
        "detection_update_grid400_over_grid100": ratio(
            g["400"]["detection_update_ms_p50"], g["100"]["detection_update_ms_p50"], "<= 16.0"
        ),
    }
    result = report("scaling", figures, {}, ratios, details)
    plot(result, args.plot)
    details["plot"] = str(args.plot)
    if args.missions:
        return _missions(args, details, figures, ratios)
    return result


def _missions(args: argparse.Namespace, details: dict[str, Any], figures: dict[str, Any],
              ratios: dict[str, Any]) -> dict:
    minutes = sorted(float(m) for m in args.missions.split(","))
    pts = mission_points(minutes)
    details["missions"] = pts
    first, last = pts[f"{minutes[0]:g}"], pts[f"{minutes[-1]:g}"]
    for key, p in pts.items():
        figures[f"mission_wall_s_{key}min"] = p["mission_wall_s"]
        figures[f"peak_rss_mb_total_{key}min"] = p["peak_rss_mb_total"]
    ratios[f"wall_per_minute_{minutes[-1]:g}_over_{minutes[0]:g}"] = ratio(
        last["wall_s_per_mission_minute"], first["wall_s_per_mission_minute"], "<= 1.1"
    )
    ratios[f"peak_rss_total_{minutes[-1]:g}_over_{minutes[0]:g}"] = ratio(
        last["peak_rss_mb_total"], first["peak_rss_mb_total"], "<= 1.1"
    )
    mission_plot = args.plot.with_name(args.plot.stem + "-missions.png")
    plot_missions(pts, mission_plot)
    details["missions_plot"] = str(mission_plot)
    return report("scaling", figures, {}, ratios, details)
