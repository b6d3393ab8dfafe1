"""Per-port tallies of a fuzz run and the report written from them (JSON + markdown).

Findings are what issue 13 asks to be zero: a service process that died or restarted, a
request with no answer within the timeout, and a state change caused by input that was not
answered ``ok``. Beside them the report lists answers the contract did not allow (e.g. ``ok``
for a payload the contract refuses, or ``internal``), replies whose repeated request id got a
different answer, and observations about the contracts themselves (a wrong value they accept).
"""

from __future__ import annotations

import collections
import re
import statistics
from dataclasses import dataclass, field
from typing import Any

from deploy.fuzz.payloads import Case, Verdict

#: Answers the bus remembers per request id (a repeat gets them again); the others are
#: transient (`common.bus.Bus._answer`).
CACHED_CODES = frozenset({"ok", "decode", "invalid"})
UNANSWERED = frozenset({"timeout", "no_reply"})
MAX_EXAMPLES = 12
#: Prefix of the reason of an ``invalid`` answer that is the handler's own fault: the message
#: it built (its reply, or one it publishes) fails its contract (pydantic names the model).
REPLY_BROKE = "[the handler built a message its contract refuses] "


@dataclass
class Result:
    """One request or publication and what came of it."""

    case: Case
    payload_bytes: int
    verdict: Verdict
    code: str  # a reply code, "timeout", "no_reply", or "sent" for a publication
    reason: str = ""
    reply: bytes | None = None
    latency_ms: float = 0.0
    second: Result | None = None  # the replay's second request
    index: int = 0


def _example(result: Result, **extra: Any) -> dict[str, Any]:
    return {
        "case": result.index,
        "category": result.case.category,
        "detail": result.case.detail[:160],
        "bytes": result.payload_bytes,
        "code": result.code,
        "reason": result.reason[:200],
        **extra,
    }


@dataclass
class PortStats:
    """The tally of one target."""

    name: str
    kind: str
    key: str
    role: str
    limit: int
    services: tuple[str, ...]
    mutating: str
    any_schema: bool = False  # a relay port: every registered message is valid on it
    tried: int = 0
    contract_valid: int = 0
    withheld: int = 0
    categories: collections.Counter = field(default_factory=collections.Counter)
    replies: collections.Counter = field(default_factory=collections.Counter)
    replies_by_category: dict[str, collections.Counter] = field(default_factory=dict)
    latency_ms: dict[str, list[float]] = field(default_factory=dict)
    unexpected: list[dict[str, Any]] = field(default_factory=list)
    unexpected_count: int = 0
    unanswered: list[dict[str, Any]] = field(default_factory=list)
    unanswered_count: int = 0
    replay: collections.Counter = field(default_factory=collections.Counter)
    replay_mismatch: list[dict[str, Any]] = field(default_factory=list)
    state_checks: int = 0
    state_changes_valid: int = 0
    state_changes_invalid: list[dict[str, Any]] = field(default_factory=list)
    state_changes_invalid_count: int = 0
    accepted_wrong: collections.Counter = field(default_factory=collections.Counter)
    invalid_reasons: collections.Counter = field(default_factory=collections.Counter)
    crashes: list[dict[str, Any]] = field(default_factory=list)
    drops_logged: dict[str, int] = field(default_factory=dict)
    observed: list[str] = field(default_factory=list)
    wall_s: float = 0.0

    # recording ---------------------------------------------------------------------------
    def record(self, result: Result) -> None:
        """Count a request (and its replay) and check its answer against the contract."""
        self.tried += 1
        self.categories[result.case.category] += 1
        if result.verdict.contract_valid:
            self.contract_valid += 1
        self._answer(result)
        if result.case.category in ("field", "envelope") and result.verdict.contract_valid and not (
                self.any_schema and result.case.detail.startswith("schema ")):
            self.accepted_wrong[result.case.detail[:120]] += 1
        second = result.second
        if second is not None:
            self._answer(second, replay_of=result)

    def _answer(self, result: Result, replay_of: Result | None = None) -> None:
        code = result.code
        self.replies[code] += 1
        category = result.case.category if replay_of is None else "replay (the repeat)"
        self.replies_by_category.setdefault(category, collections.Counter())[code] += 1
        self.latency_ms.setdefault(code, []).append(result.latency_ms)
        if code in UNANSWERED:
            self.unanswered_count += 1
            if len(self.unanswered) < MAX_EXAMPLES:
                self.unanswered.append(_example(result))
            return
        if code == "sent":
            return
        if code == "invalid":
            self.invalid_reasons[_shape_of(result.reason)] += 1
        allowed = result.verdict.codes
        if replay_of is not None:
            self.replay["tried"] += 1
            first = replay_of
            if result.verdict.codes == {"too_large"}:
                self.replay["repeat too large (refused before the reply window)"] += 1
            elif first.code in CACHED_CODES:
                same = result.reply == first.reply and result.code == first.code
                self.replay["same answer" if same else "different answer"] += 1
                if not same:
                    self.replay_mismatch.append(_example(result, first_code=first.code))
                return
            else:
                self.replay[f"first answer not remembered ({first.code}): repeat answered "
                            "afresh"] += 1
        if code == "internal" or code not in allowed or result.reason.startswith(REPLY_BROKE):
            self.unexpected_count += 1
            if len(self.unexpected) < MAX_EXAMPLES:
                self.unexpected.append(_example(result, allowed=sorted(allowed)))

    def state_change(self, result: Result, what: list[str]) -> None:
        self.state_changes_invalid_count += 1
        if len(self.state_changes_invalid) < MAX_EXAMPLES:
            self.state_changes_invalid.append(_example(result, changed=what))

    # reporting ---------------------------------------------------------------------------
    @property
    def findings(self) -> int:
        return (
            len(self.crashes) + self.unanswered_count + self.state_changes_invalid_count
            + self.unexpected_count + len(self.replay_mismatch)
        )

    def to_json(self) -> dict[str, Any]:
        lat = {
            code: {
                "n": len(v),
                "p50": round(statistics.median(v), 3),
                "p99": round(sorted(v)[min(len(v) - 1, int(0.99 * len(v)))], 3),
                "max": round(max(v), 3),
            }
            for code, v in sorted(self.latency_ms.items())
            if v and code != "sent"
        }
        return {
            "port": self.name,
            "kind": self.kind,
            "key": self.key,
            "as_role": self.role,
            "services": list(self.services),
            "limit_bytes": self.limit,
            "valid_input_may_change_state": self.mutating or False,
            "tried": self.tried,
            "withheld_valid": self.withheld,
            "contract_valid": self.contract_valid,
            "contract_invalid": self.tried - self.contract_valid,
            "categories": dict(sorted(self.categories.items())),
            "replies": dict(sorted(self.replies.items())),
            "replies_by_category": {
                k: dict(sorted(v.items())) for k, v in sorted(self.replies_by_category.items())
            },
            "latency_ms": lat,
            "crashes": self.crashes,
            "unanswered": self.unanswered_count,
            "unanswered_examples": self.unanswered,
            "unexpected_answers": self.unexpected_count,
            "unexpected_examples": self.unexpected,
            "replays": dict(sorted(self.replay.items())),
            "replay_mismatches": self.replay_mismatch,
            "state": {
                "observed": self.observed,
                "checks": self.state_checks,
                "changes_from_valid_ok_input": self.state_changes_valid,
                "changes_from_invalid_input": self.state_changes_invalid_count,
                "examples": self.state_changes_invalid,
            },
            "contract_accepts": dict(self.accepted_wrong.most_common(20)),
            "invalid_reasons": dict(self.invalid_reasons.most_common(12)),
            "drops_logged": self.drops_logged,
            "wall_s": round(self.wall_s, 1),
            "findings": self.findings,
        }


def _shape_of(reason: str) -> str:
    """A handler's refusal with its numbers masked, so refusals of one kind count together
    (the report lists them: a refusal that is really an accident reads differently)."""
    return re.sub(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?", "#", reason)[:140]


def totals(ports: list[dict[str, Any]], crashes: list[dict[str, Any]]) -> dict[str, Any]:
    replies: collections.Counter = collections.Counter()
    for p in ports:
        replies.update(p["replies"])
    return {
        "ports": len(ports),
        "payloads": sum(p["tried"] for p in ports),
        "min_per_port": min((p["tried"] for p in ports), default=0),
        "replies": dict(sorted(replies.items())),
        "crashes": len(crashes),
        "unanswered": sum(p["unanswered"] for p in ports),
        "state_changes_from_invalid_input": sum(
            p["state"]["changes_from_invalid_input"] for p in ports
        ),
        "unexpected_answers": sum(p["unexpected_answers"] for p in ports),
        "replay_mismatches": sum(len(p["replay_mismatches"]) for p in ports),
    }


def markdown(report: dict[str, Any]) -> str:
    """A short summary: the command, the date, the totals and one line per port."""
    t = report["totals"]
    lines = [
        "# Fuzz run of the intake (issue 13)",
        "",
        f"Command: `{report['command']}`  ",
        f"Date: {report['date']} ({report['wall_s']:.0f} s wall, seed {report['seed']}, "
        f"git {report['git']})",
        "",
        f"{t['payloads']} payloads over {t['ports']} ports (at least {t['min_per_port']} per "
        f"port): **{t['crashes']} crashes, {t['unanswered']} unanswered, "
        f"{t['state_changes_from_invalid_input']} state changes from invalid input**, "
        f"{t['unexpected_answers']} answers the contract does not allow, "
        f"{t['replay_mismatches']} repeated ids answered differently.",
        "",
        "Replies: " + ", ".join(f"{k} {v}" for k, v in t["replies"].items()) + ".",
        "",
        "| port | as | tried | contract-valid | ok | too_large | decode | invalid | expired "
        "| unavailable | internal | unanswered | state checks | changed (valid ok) | changed "
        "(invalid) | crashes |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in report["ports"]:
        r = p["replies"]
        cells = [r.get(c, 0) for c in ("ok", "too_large", "decode", "invalid", "expired",
                                       "unavailable", "internal")]
        if p["kind"] == "sub":
            cells = ["—"] * len(cells)
        lines.append(
            f"| {p['port']} | {p['as_role']} | {p['tried']} | {p['contract_valid']} | "
            + " | ".join(str(c) for c in cells)
            + f" | {p['unanswered']} | {p['state']['checks']} | "
            f"{p['state']['changes_from_valid_ok_input']} | "
            f"{p['state']['changes_from_invalid_input']} | {len(p['crashes'])} |"
        )
    notes = report.get("notes") or []
    if notes:
        lines += ["", "Notes:", "", *[f"- {n}" for n in notes]]
    lines += ["", "Refusals of contract-valid requests by the handlers (``invalid``), most "
              "common first (numbers as #):", ""]
    for p in report["ports"]:
        reasons = list(p.get("invalid_reasons", {}).items())[:3]
        if reasons:
            lines.append(f"- {p['port']}: " + "; ".join(f"{r} ({n}x)" for r, n in reasons))
    if report.get("tracebacks"):
        lines += ["", "Tracebacks in the services' logs: " + ", ".join(
            f"{k} {len(v)}" for k, v in report["tracebacks"].items())]
    accepted = {
        k: v for p in report["ports"] for k, v in p["contract_accepts"].items()
    }
    if accepted:
        lines += ["", "Wrong values the contracts accept (observations, not findings):", ""]
        lines += [f"- {k} ({v}x)" for k, v in sorted(accepted.items())]
    return "\n".join(lines) + "\n"
