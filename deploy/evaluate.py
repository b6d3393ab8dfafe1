"""Run the Table I study: ``python deploy/evaluate.py --methods bl-eto fixed random --trials 5``.

Runs one ``deploy/up.py`` mission per (method, seed) as a subprocess, each on its own router
port (``--port-base + i``), at most ``--jobs`` at a time (default 1: this is a 2-core machine
and a mission uses both). Shows progress, collects each mission's ``report.json`` (written by
the evaluator) and writes

- ``DIR/table.json``: keyed by method, each with ``<field>_mean`` / ``<field>_std`` for the
  fields in `FIELDS` (``fraction_found``, ``path_length_m``, ``images``, ``false_detections``,
  ...), ``trials``, ``seeds`` and ``failed_seeds``;
- ``DIR/table.md``: Table I's columns and more, beside the paper's figures.

Std is the sample standard deviation (ddof = 1, 0 for a single trial); the paper does not say
which it used. Missions go to ``DIR/<method>/seed_<S>/`` (``up.log`` holds up.py's output);
``--skip-existing`` reuses a mission whose report.json is already there.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
METHODS = ("bl-eto", "fixed", "random")
ROW_ORDER = ("fixed", "random", "bl-eto")  # the paper's row order

FIELDS = (
    "fraction_found",
    "rocks_found",
    "rocks_total",
    "rocks_found_one_to_one",
    "false_detections",
    "unlocalised_detections",
    "path_length_m",
    "odometer_m",
    "images",
    "image_label_accuracy",
    "coarse_replans",
    "fine_replans",
    "mission_time_s",
    "wall_s",
)

#: Table I of the paper (5 trials of 90 min each).
PAPER_TABLE: dict[str, dict[str, Any]] = {
    "fixed": {
        "name": "ETO Fixed Camera",
        "fraction_found_mean": 0.3016,
        "fraction_found_std": 0.0809,
        "path_length_m_mean": 1576.2,
    },
    "random": {
        "name": "ETO Random Camera Path",
        "fraction_found_mean": 0.2381,
        "fraction_found_std": 0.0583,
        "path_length_m_mean": 1598.2,
    },
    "bl-eto": {
        "name": "BL-ETO Optimized Camera",
        "fraction_found_mean": 0.5810,
        "fraction_found_std": 0.0923,
        "path_length_m_mean": 755.7,
    },
}


# --------------------------------------------------------------------------------------------
# aggregation (pure)


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, 0.0
    var = sum((v - mean) ** 2 for v in values) / (len(values) - 1)
    return mean, math.sqrt(var)


def aggregate(
    reports: Iterable[Mapping[str, Any]], failed: Iterable[tuple[str, int]] = ()
) -> dict[str, dict[str, Any]]:
    """Per-method mean and sample std of every field in `FIELDS` over mission reports.

    :param reports: evaluator reports (``report.json`` contents), any methods, any order
    :param failed: ``(method, seed)`` of missions that gave no report
    :return: ``{method: {"trials", "seeds", "failed_seeds", "<field>_mean", "<field>_std"}}``;
        a field missing (or null) in every report of a method has mean and std None
    """
    by_method: dict[str, list[Mapping[str, Any]]] = {}
    for rep in reports:
        by_method.setdefault(str(rep["method"]), []).append(rep)
    failures: dict[str, list[int]] = {}
    for method, seed in failed:
        failures.setdefault(method, []).append(seed)
    table: dict[str, dict[str, Any]] = {}
    for method in sorted(set(by_method) | set(failures)):
        reps = by_method.get(method, [])
        row: dict[str, Any] = {
            "trials": len(reps),
            "seeds": sorted(r.get("seed") for r in reps),
            "failed_seeds": sorted(failures.get(method, [])),
        }
        for f in FIELDS:
            vals = [float(r[f]) for r in reps if isinstance(r.get(f), int | float)]
            row[f"{f}_mean"], row[f"{f}_std"] = _mean_std(vals)
        table[method] = row
    return table


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100.0 * v:.2f} %"


def _num(v: float | None, fmt: str = ".1f", unit: str = "") -> str:
    return "–" if v is None else f"{v:{fmt}}{unit}"


def render_markdown(
    table: Mapping[str, Mapping[str, Any]],
    minutes: float | None = None,
    paper: Mapping[str, Mapping[str, Any]] = PAPER_TABLE,
) -> str:
    """Table I as markdown: our columns, then the paper's beside them."""
    methods = [m for m in ROW_ORDER if m in table] + sorted(set(table) - set(ROW_ORDER))
    head = (
        "| Method | Trials | Avg rocks found | Std rocks found | Path length | Images | "
        "False det. | Label acc. | Paper: avg found | Paper: std | Paper: path |"
    )
    lines = [
        f"# Table I: rocks found{f' in {minutes:g} min' if minutes else ''}",
        "",
        head,
        "|" + "|".join(["---"] * 11) + "|",
    ]
    for m in methods:
        r, p = table[m], paper.get(m, {})
        name = p.get("name", m)
        lines.append(
            f"| {name} (`{m}`) | {r['trials']} | {_pct(r.get('fraction_found_mean'))} | "
            f"{_pct(r.get('fraction_found_std'))} | "
            f"{_num(r.get('path_length_m_mean'), '.1f', ' m')} | "
            f"{_num(r.get('images_mean'), '.1f')} | "
            f"{_num(r.get('false_detections_mean'), '.1f')} | "
            f"{_pct(r.get('image_label_accuracy_mean'))} | "
            f"{_pct(p.get('fraction_found_mean'))} | {_pct(p.get('fraction_found_std'))} | "
            f"{_num(p.get('path_length_m_mean'), '.1f', ' m')} |"
        )
    lines += [
        "",
        "Rocks found: fraction of the true rocks with a detection within the found radius "
        "(5 m, Fig. 4 caption), mean and sample std over trials. Paper: Table I, 5 trials "
        "of 90 min.",
        "",
        "| Method | Rocks found (of total) | 1-to-1 found | Unlocalised det. | Odometer | "
        "Coarse / fine replans | Mission time | Wall time | Seeds | Failed |",
        "|" + "|".join(["---"] * 10) + "|",
    ]
    for m in methods:
        r = table[m]
        lines.append(
            f"| `{m}` | {_num(r.get('rocks_found_mean'))} ± {_num(r.get('rocks_found_std'))} "
            f"(of {_num(r.get('rocks_total_mean'))}) | "
            f"{_num(r.get('rocks_found_one_to_one_mean'))} | "
            f"{_num(r.get('unlocalised_detections_mean'))} | "
            f"{_num(r.get('odometer_m_mean'), '.1f', ' m')} | "
            f"{_num(r.get('coarse_replans_mean'))} / {_num(r.get('fine_replans_mean'))} | "
            f"{_num(_div(r.get('mission_time_s_mean'), 60.0), '.1f', ' min')} | "
            f"{_num(r.get('wall_s_mean'), '.0f', ' s')} | "
            f"{', '.join(str(s) for s in r['seeds']) or '–'} | "
            f"{', '.join(str(s) for s in r['failed_seeds']) or '–'} |"
        )
    return "\n".join(lines) + "\n"


def _div(v: float | None, d: float) -> float | None:
    return None if v is None else v / d


# --------------------------------------------------------------------------------------------
# running missions


@dataclass
class Mission:
    index: int
    method: str
    seed: int
    port: int
    out: Path

    @property
    def report(self) -> Path:
        return self.out / "report.json"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python deploy/evaluate.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    p.add_argument("--trials", type=int, default=5, help="seeds 0..trials-1 (default 5)")
    p.add_argument("--seeds", type=int, nargs="+", help="explicit seeds (overrides --trials)")
    p.add_argument("--minutes", type=float, default=90.0, help="mission length [min]")
    p.add_argument("--out", type=Path, help="study directory (default runs/study-<timestamp>)")
    p.add_argument("--jobs", type=int, default=1, help="missions in parallel (default 1)")
    p.add_argument("--port-base", type=int, default=7450, help="router port of mission 0")
    p.add_argument(
        "--timeout",
        type=float,
        default=7200.0,
        help="wall-time limit per mission [s] (default %(default)s)",
    )
    p.add_argument("--config", type=Path, help="passed to up.py --config")
    p.add_argument("--deployment", type=Path, help="passed to up.py --deployment")
    p.add_argument(
        "--skip-existing", action="store_true", help="reuse missions whose report.json exists"
    )
    return p.parse_args(argv)


def up_argv(args: argparse.Namespace, m: Mission) -> list[str]:
    argv = [
        sys.executable,
        str(REPO / "deploy" / "up.py"),
        "--method",
        m.method,
        "--seed",
        str(m.seed),
        "--out",
        str(m.out),
        "--port",
        str(m.port),
        "--minutes",
        f"{args.minutes:g}",
        "--quiet",
    ]
    if args.config:
        argv += ["--config", str(args.config)]
    if args.deployment:
        argv += ["--deployment", str(args.deployment)]
    return argv


def _summary(rep: Mapping[str, Any]) -> str:
    return (
        f"found {rep.get('rocks_found')}/{rep.get('rocks_total')} "
        f"({_pct(rep.get('fraction_found'))}), path {_num(rep.get('path_length_m'))} m, "
        f"{rep.get('images')} images, {rep.get('false_detections')} false"
    )


async def run_mission(args: argparse.Namespace, m: Mission, total: int) -> dict | None:
    tag = f"[{m.index + 1}/{total}] {m.method} seed {m.seed}"
    if args.skip_existing and m.report.exists():
        rep = json.loads(m.report.read_text())
        print(f"{tag}: existing report, {_summary(rep)}", flush=True)
        return rep
    m.out.mkdir(parents=True, exist_ok=True)
    m.report.unlink(missing_ok=True)
    t0 = time.monotonic()
    print(f"{tag}: started (port {m.port}, {m.out})", flush=True)
    with open(m.out / "up.log", "wb") as log:
        proc = await asyncio.create_subprocess_exec(
            *up_argv(args, m),
            cwd=str(REPO),
            stdin=asyncio.subprocess.DEVNULL,
            stdout=log,
            stderr=asyncio.subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            code = await asyncio.wait_for(proc.wait(), args.timeout)
        except (TimeoutError, asyncio.CancelledError) as exc:
            await _stop(proc)
            if isinstance(exc, asyncio.CancelledError):
                raise
            print(f"{tag}: TIMEOUT after {args.timeout:.0f} s (see {m.out / 'up.log'})", flush=True)
            return None
    wall = time.monotonic() - t0
    if code != 0 or not m.report.exists():
        print(f"{tag}: FAILED (exit {code}, {wall:.0f} s; see {m.out / 'up.log'})", flush=True)
        return None
    rep = json.loads(m.report.read_text())
    print(f"{tag}: {_summary(rep)}, {wall:.0f} s", flush=True)
    return rep


async def _stop(proc: asyncio.subprocess.Process, grace_s: float = 15.0) -> None:
    """SIGTERM the mission's process group (up.py stops its services), then SIGKILL."""
    if proc.returncode is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        await asyncio.wait_for(proc.wait(), grace_s)
    except TimeoutError:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        await proc.wait()


def write_tables(out: Path, table: dict[str, dict[str, Any]], minutes: float) -> None:
    (out / "table.json").write_text(json.dumps(table, indent=1))
    (out / "table.md").write_text(render_markdown(table, minutes))


async def study(args: argparse.Namespace) -> int:
    out = args.out or REPO / "runs" / time.strftime("study-%Y%m%d-%H%M%S")
    out = out.resolve()
    seeds = args.seeds if args.seeds is not None else list(range(args.trials))
    missions = [
        Mission(i, method, seed, args.port_base + i, out / method / f"seed_{seed}")
        for i, (method, seed) in enumerate((m, s) for m in args.methods for s in seeds)
    ]
    print(
        f"study: {len(missions)} missions ({', '.join(args.methods)} x seeds {seeds}), "
        f"{args.minutes:g} min each, {args.jobs} at a time -> {out}",
        flush=True,
    )
    gate = asyncio.Semaphore(max(1, args.jobs))
    results: dict[int, dict | None] = {}

    async def one(m: Mission) -> None:
        async with gate:
            results[m.index] = await run_mission(args, m, len(missions))

    tasks = [asyncio.ensure_future(one(m)) for m in missions]
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    stopper = asyncio.ensure_future(stop.wait())
    everything = asyncio.ensure_future(asyncio.gather(*tasks, return_exceptions=True))
    await asyncio.wait({everything, stopper}, return_when=asyncio.FIRST_COMPLETED)
    interrupted = stop.is_set() and not everything.done()
    if interrupted:
        print("study: interrupted, stopping running missions", flush=True)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    stopper.cancel()
    reports = [r for r in results.values() if r is not None]
    failed = [(m.method, m.seed) for m in missions if results.get(m.index) is None]
    table = aggregate(reports, failed)
    out.mkdir(parents=True, exist_ok=True)
    write_tables(out, table, args.minutes)
    print(render_markdown(table, args.minutes), flush=True)
    print(
        f"study: {len(reports)}/{len(missions)} missions scored -> {out / 'table.md'}", flush=True
    )
    if interrupted:
        return 130
    return 0 if not failed else 1


def main(argv: list[str] | None = None) -> int:
    return asyncio.run(study(parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
