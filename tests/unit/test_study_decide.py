"""The protocol's decision rule (deploy/study/decide.py): Holm's adjustment and the verdicts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deploy.study.decide import decide, holm, to_markdown, verdict


def test_holm_adjusts_step_down_and_keeps_the_input_order() -> None:
    # sorted 0.01, 0.02, 0.04 of m = 3: 3 x 0.01 = 0.03, 2 x 0.02 = 0.04, 1 x 0.04 = 0.04
    assert holm([0.04, 0.01, 0.02]) == pytest.approx([0.04, 0.03, 0.04])
    # monotone: a later raw product below an earlier adjusted value takes the earlier one
    assert holm([0.02, 0.021]) == pytest.approx([0.04, 0.04])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert holm([]) == []


def test_verdicts_follow_the_interval_only() -> None:
    assert verdict("bl-eto", "fixed", [0.01, 0.2]) == "bl-eto better than fixed"
    assert verdict("bl-eto", "random", [-0.2, -0.01]) == "bl-eto worse than random"
    assert verdict("bl-eto", "random", [-0.01, 0.2]) == "no difference established"
    assert "reproduced" in verdict("random", "fixed", [-0.2, -0.01])
    assert "not reproduced" in verdict("random", "fixed", [0.01, 0.2])
    assert verdict("random", "fixed", [-0.1, 0.1]) == "no difference established"


def _table(tmp_path: Path, name: str, comparisons: list[dict]) -> Path:
    study = tmp_path / name
    study.mkdir()
    table = {"study": {"name": name}, "comparisons": comparisons}
    (study / "table.json").write_text(json.dumps(table))
    return study


def _comparison(a: str, b: str, ci: list[float], p: float, field: str = "fraction_found"):
    return {"kind": "method", "field": field, "a": a, "b": b, "n": 10, "mean": sum(ci) / 2,
            "ci": ci, "wins": 7, "ties": 1, "losses": 2, "wilcoxon_p": p}


def test_decide_takes_the_primary_comparisons_of_every_study_into_one_holm_family(
    tmp_path: Path,
) -> None:
    mission = _table(tmp_path, "m", [
        _comparison("bl-eto", "fixed", [0.1, 0.3], 0.001),
        _comparison("bl-eto", "random", [0.05, 0.2], 0.02),
        _comparison("random", "fixed", [-0.05, 0.1], 0.3),
        _comparison("bl-eto", "fixed", [5.0, 9.0], 0.001, field="path_length_m"),  # not primary
    ])
    paper = _table(tmp_path, "p", [_comparison("bl-eto", "fixed", [0.01, 0.1], 0.015)])
    decision = decide([mission, paper])
    rows = decision["rows"]
    assert decision["family_size"] == 4 and len(rows) == 6
    by = {(r["study"], r["a"], r["b"]): r for r in rows}
    # Holm over 0.001, 0.02, 0.3, 0.015: 4 x 0.001, 2 x 0.02 (after 3 x 0.015 = 0.045), 0.3
    assert by["m", "bl-eto", "fixed"]["holm_p"] == pytest.approx(0.004)
    assert by["p", "bl-eto", "fixed"]["holm_p"] == pytest.approx(0.045)
    assert by["m", "bl-eto", "random"]["holm_p"] == pytest.approx(0.045)
    assert by["m", "random", "fixed"]["holm_p"] == pytest.approx(0.3)
    assert by["m", "bl-eto", "random"]["robust"] and not by["m", "random", "fixed"]["robust"]
    assert by["p", "bl-eto", "random"]["missing"]  # the paper study has not run that pair yet
    text = to_markdown(decision)
    assert "Holm p (of 4)" in text and text.count("not run yet") == 2
