"""Run a study: missions through an engine, each result appended as it finishes; resume.

The study directory holds ``study.json`` (the definition, with each mission's fingerprint and
the code's git commit), ``results.jsonl`` (`deploy.study.results`), ``missions/<arm>/<method>/
seed_<S>/attempt-<n>/`` (each attempt's up.py output, ``up.log`` its log), and at the end
``table.json``, ``table.md`` and ``plots/``. A directory with results is continued only with
``resume``: missions whose latest record is a success are skipped, failed ones run again, and a
record of the same mission with another fingerprint (config, overrides, minutes changed) is an
error, so one directory never mixes two definitions of a mission. ``reuse`` names other study
directories: a mission not finished here whose fingerprint matches a success there is taken
over (its record copied under this study's key, with ``reused_from``) instead of run again,
e.g. a ladder's first and last rungs from the studies of the two configurations they are.

Ctrl-C (or SIGTERM) stops the running missions (each up.py stops its services) and keeps
every finished result; a second Ctrl-C stops at once.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.launcher import REPO
from deploy.study.engines import Engine, make_engine
from deploy.study.progress import State, make_progress
from deploy.study.results import (
    RESULTS,
    STUDY,
    append_result,
    latest_by_key,
    read_results,
    read_study,
    write_json,
)
from deploy.study.spec import MissionSpec, Study, StudyError

log = logging.getLogger("study")


@dataclass
class Outcome:
    study_dir: Path
    ran: list[dict[str, Any]] = field(default_factory=list)  # records written by this run
    skipped: list[str] = field(default_factory=list)  # missions finished before this run
    interrupted: bool = False
    startup_s: float = 0.0  # the engine's start-up [s]
    wall_s: float = 0.0  # first submission to last result [s]
    failed: list[str] = field(default_factory=list)  # missions whose latest record failed

    @property
    def exit_code(self) -> int:
        return 130 if self.interrupted else (1 if self.failed else 0)


def git_revision() -> dict[str, Any] | None:
    """The code's commit and whether the work tree had changes (None outside a git checkout)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": head, "dirty": bool(dirty)}


def study_definition(study: Study, missions: list[MissionSpec]) -> dict[str, Any]:
    return study.describe() | {
        "fingerprints": {m.key: m.fingerprint() for m in missions},
        "git": git_revision(),
    }


def reuse_results(
    missions: list[MissionSpec],
    records: list[dict[str, Any]],
    sources: list[Path],
    out: Path,
) -> list[dict[str, Any]]:
    """Copy into ``out``'s results the successes of other study directories that are missions
    of this study (same fingerprint: same method, seed, minutes, configuration, overrides and
    deployment) and have no success here yet; the records appended."""
    have = {k for k, r in latest_by_key(records).items() if r["status"] == "ok"}
    todo = {m.fingerprint(): m for m in missions if m.key not in have}
    taken: list[dict[str, Any]] = []
    for source in sources:
        source = source.resolve()
        for rec in latest_by_key(read_results(source / RESULTS)).values():
            spec = todo.get(rec.get("fingerprint", ""))
            if spec is None or rec["status"] != "ok":
                continue
            copy = rec | {
                "key": spec.key,
                "arm": spec.arm,
                "reused_from": {"study": str(source), "key": rec["key"]},
            }
            append_result(out / RESULTS, copy)
            taken.append(copy)
            del todo[spec.fingerprint()]
    if taken:
        sources_text = ", ".join(map(str, sources))
        log.info("took over %d finished mission(s) from %s", len(taken), sources_text)
    return taken


def finished_before(
    missions: list[MissionSpec], records: list[dict[str, Any]], study_dir: Path
) -> set[str]:
    """Keys of the missions whose latest record is a success of the same definition.

    :raises StudyError: a record of one of these missions with another fingerprint
    """
    wanted = {m.key: m.fingerprint() for m in missions}
    done = set()
    for key, rec in latest_by_key(records).items():
        if key not in wanted:
            continue
        if rec.get("fingerprint") != wanted[key]:
            raise StudyError(
                f"{study_dir / RESULTS}: {key} was run with another definition (config, "
                "overrides, minutes or deployment differ); continue it unchanged or use "
                "another --out"
            )
        if rec["status"] == "ok":
            done.add(key)
    return done


@contextlib.contextmanager
def _interrupts(flag: threading.Event) -> Any:
    """First SIGINT/SIGTERM sets ``flag``; a second SIGINT raises KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        if flag.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        flag.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_study(
    study: Study,
    engine: str = "ray",
    address: str | None = None,
    runtime_env: dict[str, Any] | None = None,
    resume: bool = False,
    progress: str = "auto",
    outputs: bool = True,
    plots: bool = True,
    reuse: list[Path] | None = None,
) -> Outcome:
    """Run the study's missions not finished yet; write its tables (and plots) at the end.

    :param engine: ``ray`` or ``local`` (`deploy.study.engines`)
    :param address: a Ray cluster to join (default: Ray embedded on this machine)
    :param resume: continue a study directory that already has results
    :param progress: ``auto``, ``live`` or ``plain`` (`deploy.study.progress`)
    :param reuse: study directories whose successes of the same missions are taken over
    :raises StudyError: the directory holds results and ``resume`` is off, or results of
        another definition of a mission
    """
    out = study.out
    out.mkdir(parents=True, exist_ok=True)
    missions = study.missions()
    records = read_results(out / RESULTS)
    if records and not resume:
        raise StudyError(
            f"{out} already holds {len(records)} result(s): --resume continues that study, "
            "or choose another --out"
        )
    if reuse:
        records += reuse_results(missions, records, list(reuse), out)
    done = finished_before(missions, records, out)
    definition = study_definition(study, missions)
    if resume and (out / STUDY).exists():
        before = read_study(out).get("git")
        if before and definition["git"] and before != definition["git"]:
            log.warning("resuming a study begun at %s on %s", before, definition["git"])
    write_json(out / STUDY, definition)
    todo = collections.deque(m for m in missions if m.key not in done)
    outcome = Outcome(out, skipped=sorted(done))
    interrupted = threading.Event()
    eng: Engine | None = None
    prog = None
    with _interrupts(interrupted):
        try:
            if todo:
                eng = make_engine(
                    engine, out, study.cpus, study.retries, study.jobs, address, runtime_env
                )
                outcome.startup_s = eng.startup_s
                state = State(len(missions), len(done), eng.slots(), len(study.arms) > 1)
                header = (
                    f"study {study.name}: {len(missions)} missions ({len(done)} done before), "
                    f"{study.minutes:g} min each, {eng.name} engine, {state.slots} at a time "
                    f"-> {out}"
                )
                prog = make_progress(progress, state, header)
                _drive(eng, todo, out, prog, interrupted, outcome)
        finally:
            if prog is not None:
                prog.close()
            if eng is not None:
                eng.close()
    outcome.interrupted = interrupted.is_set()
    latest = latest_by_key(read_results(out / RESULTS))
    outcome.failed = sorted(
        m.key for m in missions if m.key in latest and latest[m.key]["status"] != "ok"
    )
    if outputs:
        write_outputs(out, plots=plots)
    return outcome


def _drive(
    eng: Engine,
    todo: collections.deque[MissionSpec],
    out: Path,
    prog: Any,
    interrupted: threading.Event,
    outcome: Outcome,
) -> None:
    inflight: dict[Any, MissionSpec] = {}
    t0 = time.monotonic()
    cancelled = False
    while todo or inflight:
        if interrupted.is_set() and not cancelled:
            log.warning("interrupted: stopping %d running mission(s)", len(inflight))
            todo.clear()
            eng.cancel(list(inflight))
            cancelled = True
        while todo and len(inflight) < eng.slots():
            spec = todo.popleft()
            inflight[eng.submit(spec)] = spec
            prog.started(spec)
        if not inflight:
            break
        for handle, rec in eng.wait(list(inflight), timeout_s=1.0):
            spec = inflight.pop(handle)
            if rec is not None:
                append_result(out / RESULTS, rec)
                outcome.ran.append(rec)
            prog.finished(spec, rec)
        prog.tick()
    outcome.wall_s = time.monotonic() - t0


def write_outputs(study_dir: Path, plots: bool = True) -> list[Path]:
    """``table.json``, ``table.md`` and (with ``plots``) ``plots/`` from the directory's records."""
    from deploy.study.table import aggregate, render_markdown

    definition = read_study(study_dir)
    records = read_results(study_dir / RESULTS)
    table = aggregate(definition, records)
    write_json(study_dir / "table.json", table)
    (study_dir / "table.md").write_text(render_markdown(table))
    paths = [study_dir / "table.json", study_dir / "table.md"]
    if plots:
        from deploy.study.plots import write_plots

        paths += write_plots(definition, table, records, study_dir / "plots")
    return paths
