"""A study directory's record files: ``study.json`` (the definition) and ``results.jsonl``.

``results.jsonl`` gets one JSON line per finished mission attempt, appended (and fsync'ed) the
moment it finishes, so a study stopped at any point keeps every result it had; the tables and
plots are computed from these lines alone (a cluster's mission directories may sit on other
machines). A mission's latest line counts. A line cut short by a crash is skipped.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

STUDY = "study.json"
RESULTS = "results.jsonl"

log = logging.getLogger("study")


def read_results(path: Path) -> list[dict[str, Any]]:
    """Every complete record in ``path`` (none if it does not exist), in the order written."""
    if not path.exists():
        return []
    records = []
    with open(path, encoding="utf-8") as fh:
        for n, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                log.warning("%s:%d: not a complete record (cut short?), skipped", path, n)
    return records


def append_result(path: Path, record: dict[str, Any]) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(record, separators=(",", ":")) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def latest_by_key(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for rec in records:
        out[rec["key"]] = rec
    return out


def read_study(study_dir: Path) -> dict[str, Any]:
    path = study_dir / STUDY
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise FileNotFoundError(f"{study_dir}: no {STUDY} (not a study directory?)") from exc


def write_json(path: Path, data: Any) -> None:
    """Write through a temporary file, so a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)
