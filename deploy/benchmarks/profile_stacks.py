"""What a mission's sampled stacks say: each sample's category, and per-process summaries.

Pure functions over py-spy's output (`deploy.benchmarks.profile` records it): a sample is a
stack of frames, root first, leaf last, each ``(function, short file)``, with a weight in
seconds (py-spy's 1/rate). `classify` names the category of a sample by `RULES`, the first that
matches in order; `summarise_samples` adds the seconds up by category and gives the top
functions by own time (the leaf) and by total time (anywhere on the stack, once per sample).

With ``--idle`` py-spy keeps the samples of waiting threads, so a thread's samples add up to
its wall time. Which samples are waits py-spy does not say; the rules name them by the leaf
(the asyncio selector's ``select``, a thread pool's idle ``_worker``, a zenoh callback thread
sitting in Rust between callbacks: `IDLE`). A sample blocked in a C call that is not one of
those (an ``os.fsync``, a render) counts as busy: it is wall time the thread spent there.
"""

from __future__ import annotations

import dataclasses
import re
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]

Frame = tuple[str, str]  # (function name as py-spy gives it, short file)
Sample = tuple[Sequence[Frame], float]  # (stack root first, seconds)


@dataclasses.dataclass(frozen=True)
class Rule:
    """A sample is in ``category`` when a frame's short file contains ``file`` and its function
    name matches ``name`` (a regex, searched); ``where`` says which frames are looked at:
    ``"any"`` every frame of the stack, ``"leaf"`` the innermost frame only, ``"own"`` the
    innermost frame of the project's code (what the project's code was doing, with the
    libraries it called)."""

    category: str
    file: str
    name: str = ""
    where: str = "any"
    pattern: re.Pattern[str] = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "pattern", re.compile(self.name))

    def matches(self, frame: Frame) -> bool:
        return self.file in frame[1] and self.pattern.search(frame[0]) is not None


SIM = "sim_bridge/simulation.py"
# In priority order: the first rule that matches names the category. Imports first (importing
# torch runs torch's code), the simulator's entry points next (a render is the render wherever
# it is called from), then the libraries, the waits on the leaf, and the bus last and only for
# the project's innermost frame (every request handler runs below common/bus.py).
RULES: tuple[Rule, ...] = (
    Rule("start-up: imports", "<frozen importlib._bootstrap"),
    Rule("render", SIM, r"Simulation\.camera_image$"),
    Rule("capture beyond the raw render", SIM, r"Simulation\.capture$"),
    Rule(
        "physics",
        SIM,
        r"Simulation\.(drive_to|advance|_settle|_tick|place_rover|point_camera|set_camera|"
        r"_place|_command|_drive_goal|physics_state|restore)$",
    ),
    Rule("simulator set-up", SIM, r"Simulation\.(__init__|_build|_load_\w+)$"),
    Rule("IPOPT/CasADi", "casadi/"),
    Rule("torch inference", "torch/"),
    Rule("msgpack encode/decode", "common/codec.py"),
    Rule("msgpack encode/decode", "msgpack/"),
    Rule("message validation (pydantic)", "common/messages/"),
    Rule("message validation (pydantic)", "pydantic"),
    Rule("fsync/IO", "common/durable.py"),
    Rule("fsync/IO", "common/journal.py"),
    Rule("logging", "logging/"),
    Rule("asyncio idle", "selectors.py", r"select$", where="leaf"),
    Rule("thread idle", "threading.py", r"(wait|join|_wait_for_tstate_lock)$", where="leaf"),
    Rule("thread idle", "concurrent/futures/thread.py", r"_worker$", where="leaf"),
    Rule("thread idle", "asyncio/unix_events.py", r"_do_waitpid$", where="leaf"),
    Rule("thread idle", "common/audit.py", r"StdoutAudit\._run$", where="leaf"),  # reads a pipe
    Rule("thread idle", "ssl.py", r"SSLSocket\.(read|recv\w*)$", where="leaf"),
    # zenoh's callback threads (pyo3 closures) between callbacks: in Rust, waiting or working
    # (their CPU is in the thread's cpu_s, from /proc)
    Rule("native thread (zenoh callbacks)", "threading.py", r"Thread\.run$", where="leaf"),
    Rule("asyncio loop", "asyncio/", where="leaf"),
    Rule("zenoh (bus)", "common/bus.py", where="own"),
    Rule("zenoh (bus)", "zenoh/"),
)
OTHER = "other Python"
NO_FRAME = "no Python frame"
CATEGORIES: tuple[str, ...] = (*dict.fromkeys(r.category for r in RULES), OTHER, NO_FRAME)
IDLE = frozenset(
    {"asyncio idle", "thread idle", "native thread (zenoh callbacks)", NO_FRAME}
)
PROJECT_DIRS = ("common/", "services/", "sim_bridge/", "deploy/")


def short_file(path: str, repo: Path = REPO) -> str:
    """A frame's file without the machine's prefix: the package path below site-packages, the
    path in ``repo``, or the standard library's module path (``asyncio/events.py``)."""
    if "site-packages/" in path:
        return path.rsplit("site-packages/", 1)[1]
    prefix = str(repo) + "/"
    if path.startswith(prefix):
        return path[len(prefix):]
    match = re.search(r"/lib/python3\.\d+/(.*)$", path)
    return match.group(1) if match else path


def is_project(frame: Frame) -> bool:
    return frame[1].startswith(PROJECT_DIRS)


def classify(stack: Sequence[Frame], rules: Iterable[Rule] = RULES) -> str:
    """The category of one sample; ``stack`` is root first, leaf last (speedscope's order)."""
    if not stack:
        return NO_FRAME
    own = next((f for f in reversed(stack) if is_project(f)), None)
    for rule in rules:
        if rule.where == "leaf":
            hit = rule.matches(stack[-1])
        elif rule.where == "own":
            hit = own is not None and rule.matches(own)
        else:
            hit = any(rule.matches(f) for f in stack)
        if hit:
            return rule.category
    return OTHER


def label(frame: Frame) -> str:
    return f"{frame[0]} ({frame[1]})"


def own_file(stack: Sequence[Frame]) -> str:
    """The file of the innermost project frame of a sample (its leaf's file if none)."""
    own = next((f for f in reversed(stack) if is_project(f)), None)
    return (own or stack[-1])[1] if stack else ""


def _largest(seconds_of: dict[str, float], top: int) -> list[tuple[str, float]]:
    return sorted(seconds_of.items(), key=lambda kv: (-kv[1], kv[0]))[:top]


def summarise_samples(samples: Iterable[Sample], top: int = 15) -> dict[str, Any]:
    """Seconds by category (``other Python`` also by the project file it ran in), busy (not
    `IDLE`) seconds, and the top functions by own and by total time of weighted samples.
    Each distinct stack is classified once (a mission has millions of samples, mostly the
    same few idle stacks)."""
    weight_of: dict[tuple[Frame, ...], float] = defaultdict(float)
    for stack, weight in samples:
        weight_of[tuple(stack)] += weight
    by_cat: dict[str, float] = defaultdict(float)
    own: dict[str, float] = defaultdict(float)
    total: dict[str, float] = defaultdict(float)
    cat_of_own: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    other: dict[str, float] = defaultdict(float)
    seconds = 0.0
    for stack, weight in weight_of.items():
        seconds += weight
        cat = classify(stack)
        by_cat[cat] += weight
        if cat == OTHER:
            other[own_file(stack)] += weight
        if stack:
            leaf = label(stack[-1])
            own[leaf] += weight
            cat_of_own[leaf][cat] += weight
            for name in {label(f) for f in stack}:
                total[name] += weight

    def rows(seconds_of: dict[str, float], with_cat: bool) -> list[dict[str, Any]]:
        out = []
        for name, s in _largest(seconds_of, top):
            row: dict[str, Any] = {"function": name, "s": round(s, 3),
                                   "share": round(s / seconds, 4) if seconds else 0.0}
            if with_cat:
                row["category"] = _largest(cat_of_own[name], 1)[0][0]
            out.append(row)
        return out

    return {
        "sampled_s": round(seconds, 3),
        "busy_s": round(sum(v for c, v in by_cat.items() if c not in IDLE), 3),
        "by_category_s": {c: round(by_cat[c], 3) for c in CATEGORIES if by_cat.get(c)},
        "other_python_by_file_s": {k: round(v, 3) for k, v in _largest(other, top)},
        "top_own": rows(own, True),
        "top_total": rows(total, False),
    }


def speedscope_threads(
    doc: dict[str, Any], repo: Path = REPO
) -> list[tuple[str, list[Sample]]]:
    """(thread name, weighted samples) of a py-spy speedscope file (one profile a thread)."""
    frames = [(f["name"], short_file(f.get("file") or "", repo)) for f in doc["shared"]["frames"]]
    threads = []
    for prof in doc["profiles"]:
        samples: list[Sample] = [
            ([frames[i] for i in s], float(w))
            for s, w in zip(prof["samples"], prof["weights"], strict=True)
        ]
        threads.append((prof["name"], samples))
    return threads


def collapsed(threads: list[tuple[str, list[Sample]]]) -> str:
    """Folded stacks, ``thread;root;...;leaf milliseconds`` a line: flamegraph.pl's input."""
    counts: dict[str, float] = defaultdict(float)
    for thread, samples in threads:
        for stack, weight in samples:
            counts[";".join([thread, *(label(f) for f in stack)])] += weight
    return "".join(f"{k} {round(v * 1000)}\n" for k, v in sorted(counts.items()))


THREAD_ID = re.compile(r"^Thread (\d+)\b")  # py-spy names a thread by its OS thread id


def summarise_process(
    threads: list[tuple[str, list[Sample]]],
    pid: int | None = None,
    threads_cpu_s: dict[int, float] | None = None,
    top: int = 15,
) -> dict[str, Any]:
    """One process: all its threads together (`summarise_samples`), and per thread its sampled
    seconds by category with its CPU seconds (``threads_cpu_s`` by OS thread id); the main
    thread (id ``pid``, else the first) again as ``main_thread``."""
    out = summarise_samples((s for _, ss in threads for s in ss), top)
    out["threads"] = {}
    for name, samples in threads:
        one = summarise_samples(samples, 1)
        match = THREAD_ID.match(name)
        tid = int(match.group(1)) if match else None
        cpu = (threads_cpu_s or {}).get(tid) if tid is not None else None
        out["threads"][name] = {"sampled_s": one["sampled_s"], "busy_s": one["busy_s"],
                                "cpu_s": None if cpu is None else round(cpu, 2),
                                "by_category_s": one["by_category_s"]}
        if tid is not None and tid == pid:
            out["main_thread"] = {"name": name, **out["threads"][name]}
    if "main_thread" not in out and threads:
        out["main_thread"] = {"name": threads[0][0], **out["threads"][threads[0][0]]}
    return out


def beyond_floor(
    processes: dict[str, dict[str, Any]], floor_render_s: float, floor_drive_s: float
) -> list[dict[str, Any]]:
    """Busy seconds of every process by category (``other Python`` by the project file it ran
    in), the simulator's render and physics less the floor's share of them, largest first.

    ``processes[name]`` holds ``wall_s`` and ``profile`` (a `summarise_process`). A sample is a
    fixed 1/rate of wall time, and a py-spy that lags takes fewer: seconds are scaled by the
    process's wall over its main thread's sampled seconds. Busy seconds of different processes
    overlap in wall time (the recorder and the evaluator work beside the schedule): this ranks
    the work; the executive's requests give the critical path."""
    rows = []
    for name, p in processes.items():
        prof = p.get("profile") or {}
        sampled = (prof.get("main_thread") or {}).get("sampled_s") or 0.0
        wall = p.get("wall_s") or 0.0
        scale = wall / sampled if sampled > 0 and wall > 0 else 1.0
        parts = [(c, s) for c, s in prof.get("by_category_s", {}).items()
                 if c not in IDLE and c != OTHER]
        parts += [(f"{OTHER}: {f}", s) for f, s in prof.get("other_python_by_file_s", {}).items()]
        for cat, s in parts:
            s *= scale
            if name == "sim_bridge" and cat == "render":
                s -= floor_render_s
            elif name == "sim_bridge" and cat == "physics":
                s -= floor_drive_s
            rows.append({"process": name, "category": cat, "s": round(s, 2),
                         "scale": round(scale, 3)})
    return sorted(rows, key=lambda r: (-r["s"], r["process"], r["category"]))


LAG = re.compile(r"([\d.]+)s behind in sampling")


def sampling_lag(log_text: str) -> float | None:
    """The largest lag py-spy reported in its log [s] (on a loaded machine it falls behind,
    and then misses the end of the process: lower ``--rate``); None if it never did."""
    lags = [float(x) for x in LAG.findall(log_text)]
    return max(lags) if lags else None
