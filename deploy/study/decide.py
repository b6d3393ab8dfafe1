"""The protocol's decision rule (docs/protocol.md, "Decision rule"), applied to study tables.

``python -m deploy.study decide runs/protocol-mission runs/protocol-paper`` reads each study
directory's ``table.json`` and, per configuration, takes the paired comparisons of the fraction
of rocks found that the protocol names: bl-eto − fixed, bl-eto − random, random − fixed. A
comparison's verdict comes from its 95 % paired bootstrap interval alone: wholly above 0, wholly
below 0, or neither ("no difference established", which is not a finding of equality). Beside
it, the Wilcoxon p and its Holm-adjusted value over every primary comparison given (the
protocol's six once both configurations have run): a verdict is called robust to the
multiplicity if the adjusted p is at most 0.05 too.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: The protocol's primary comparisons, a − b, in its order.
PRIMARY = (("bl-eto", "fixed"), ("bl-eto", "random"), ("random", "fixed"))
FIELD = "fraction_found"
ALPHA = 0.05


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the input's order.

    Sorted ascending p_(1) <= ... <= p_(m): adjusted p_(i) = max_{j <= i} min(1, (m - j + 1)
    p_(j)); rejecting where the adjusted value is <= alpha controls the family-wise error at
    alpha (Holm 1979).
    """
    m = len(p_values)
    order = sorted(range(m), key=lambda i: p_values[i])
    adjusted = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        adjusted[i] = running
    return adjusted


def verdict(a: str, b: str, ci: Sequence[float]) -> str:
    """The protocol's wording for ``a − b`` with 95 % interval ``ci``."""
    lo, hi = ci
    if a == "random" and b == "fixed":
        if hi < 0:
            return "fixed above random: the paper's ordering is reproduced"
        if lo > 0:
            return "random above fixed: the paper's ordering is not reproduced"
        return "no difference established"
    if lo > 0:
        return f"{a} better than {b}"
    if hi < 0:
        return f"{a} worse than {b}"
    return "no difference established"


def decide(study_dirs: Sequence[Path]) -> dict[str, Any]:
    """The decisions for the studies in ``study_dirs`` (each with a table.json)."""
    rows: list[dict[str, Any]] = []
    for study_dir in study_dirs:
        table = json.loads((Path(study_dir) / "table.json").read_text())
        name = table["study"]["name"]
        found = {
            (c["a"], c["b"]): c
            for c in table["comparisons"]
            if c["kind"] == "method" and c["field"] == FIELD
        }
        for a, b in PRIMARY:
            c = found.get((a, b))
            if c is None or c["ci"] is None or c["ci"][0] is None:
                rows.append({"study": name, "a": a, "b": b, "missing": True})
                continue
            rows.append(
                {
                    "study": name,
                    "a": a,
                    "b": b,
                    "seeds": c["n"],
                    "mean": c["mean"],
                    "ci": c["ci"],
                    "wins_ties_losses": [c["wins"], c["ties"], c["losses"]],
                    "wilcoxon_p": c["wilcoxon_p"],
                    "verdict": verdict(a, b, c["ci"]),
                }
            )
    tested = [r for r in rows if not r.get("missing") and r["wilcoxon_p"] is not None]
    for row, adjusted in zip(tested, holm([r["wilcoxon_p"] for r in tested]), strict=True):
        row["holm_p"] = adjusted
        row["robust"] = adjusted <= ALPHA and row["verdict"] != "no difference established"
    return {"field": FIELD, "alpha": ALPHA, "family_size": len(tested), "rows": rows}


def to_markdown(decision: dict[str, Any]) -> str:
    n = decision["family_size"]
    lines = [
        "| Configuration | a − b | Seeds | Mean difference | 95 % paired CI | a wins / ties / "
        f"b wins | Wilcoxon p | Holm p (of {n}) | Verdict | Robust |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in decision["rows"]:
        if r.get("missing"):
            lines.append(f"| `{r['study']}` | `{r['a']}` − `{r['b']}` | – | not run yet |"
                         " | | | | | |")
            continue
        lo, hi = r["ci"]
        w, t, losses = r["wins_ties_losses"]
        holm_p = f"{r['holm_p']:.2g}" if "holm_p" in r else "–"
        lines.append(
            f"| `{r['study']}` | `{r['a']}` − `{r['b']}` | {r['seeds']} | "
            f"{100 * r['mean']:+.1f} points | [{100 * lo:+.1f}, {100 * hi:+.1f}] | "
            f"{w} / {t} / {losses} | {r['wilcoxon_p']:.2g} | {holm_p} | {r['verdict']} | "
            f"{'yes' if r.get('robust') else 'no'} |"
        )
    return "\n".join(lines) + "\n"
