"""Taking over another study's finished missions: only the same mission (fingerprint), only
successes, only where this study has none, re-keyed under this study's arm."""

from __future__ import annotations

from pathlib import Path

from deploy.study.results import RESULTS, append_result, read_results
from deploy.study.runner import finished_before, reuse_results
from deploy.study.spec import StudyFile, resolve


def record(spec: object, status: str = "ok", found: int = 7) -> dict:
    return {
        "key": spec.key,  # type: ignore[attr-defined]
        "arm": spec.arm,  # type: ignore[attr-defined]
        "method": spec.method,  # type: ignore[attr-defined]
        "seed": spec.seed,  # type: ignore[attr-defined]
        "fingerprint": spec.fingerprint(),  # type: ignore[attr-defined]
        "status": status,
        "report": {"rocks_found": found} if status == "ok" else None,
    }


def test_reuse_takes_over_the_same_missions_only(tmp_path: Path) -> None:
    other = resolve(StudyFile(name="other", methods=["fixed", "random"], seeds=[1, 2]))
    source = tmp_path / "other"
    source.mkdir()
    by_key = {m.key: m for m in other.missions()}
    append_result(source / RESULTS, record(by_key["base/fixed/seed_1"], found=5))
    append_result(source / RESULTS, record(by_key["base/random/seed_1"], status="failed"))
    append_result(source / RESULTS, record(by_key["base/fixed/seed_2"], found=6))

    # this study: the same fixed missions under an arm of another name, and one more override
    ladder = resolve(
        StudyFile.model_validate(
            {
                "name": "lad",
                "methods": ["fixed", "random"],
                "seeds": [1, 2],
                "arms": {"r0": {}, "r1": {"overrides": ["coarse_planner.planner.horizon=24"]}},
            }
        )
    )
    out = tmp_path / "lad"
    out.mkdir()
    missions = ladder.missions()
    mine = {m.key: m for m in missions}
    append_result(out / RESULTS, record(mine["r0/fixed/seed_2"], found=9))  # run here already

    taken = reuse_results(missions, read_results(out / RESULTS), [source], out)
    assert [(r["key"], r["report"]["rocks_found"]) for r in taken] == [("r0/fixed/seed_1", 5)]
    (rec,) = taken
    assert rec["arm"] == "r0" and rec["reused_from"] == {
        "study": str(source.resolve()),
        "key": "base/fixed/seed_1",
    }
    records = read_results(out / RESULTS)
    assert len(records) == 2
    assert finished_before(missions, records, out) == {"r0/fixed/seed_1", "r0/fixed/seed_2"}
    # again: nothing left to take over
    assert reuse_results(missions, records, [source], out) == []
