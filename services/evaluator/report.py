"""The mission report (``report.json``) from what the evaluator heard (`Heard`).

Which detections and labels count (`services.evaluator.evidence`), the paper's score and the
strict one (`services.evaluator.scoring`), what the figures show (`figure_view`, read back by
`services.evaluator.figures.figure_data`) and the report itself (`assemble`), keyed as
docs/results read it; the metrics over mission time are `services.evaluator.series`. Pure
logic: no bus, no asyncio (the service passes in what only it knows: the mission clock, the
figures drawn, the run's metadata, its wall time).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from common.messages import END_OF_MISSION, ImageLabel, MissionDone
from services.evaluator.evidence import REASONS, Verdict, judge, valid_labels
from services.evaluator.heard import Heard
from services.evaluator.metrics import downsample_indices
from services.evaluator.scoring import (
    BODY_MARGIN_M,
    BODY_NEAR_M,
    HORIZON_PITCH_DEG,
    RockScore,
    StrictScore,
    ViewCounts,
    classify_false_views,
    detection_point,
    image_label_accuracy,
    labels_from_detections,
    rocks_from_truth,
    score_rocks,
    score_strict,
)

if TYPE_CHECKING:  # its module is the service's configuration (common.service)
    from services.evaluator.config import EvaluatorConfig

#: report.json ``outcome`` of a mission whose summary contradicts what the evaluator observed.
NOT_SCORED = "not scored: the summary contradicts the observations: "


def outcome(done: MissionDone | None) -> str:
    """``ran its length``, ``aborted: <the executive's reason>``, or ``no summary`` (the
    executive's `MissionDone` never came: the report is partial)."""
    if done is None:
        return "no summary"
    return "ran its length" if done.reason == END_OF_MISSION else f"aborted: {done.reason}"


def _rounded(values: list[float], digits: int = 3) -> list[float]:
    return [round(float(v), digits) for v in values]


def verdict(heard: Heard, cfg: EvaluatorConfig) -> Verdict:
    """Which detections count (`services.evaluator.evidence`); no view rule without ground
    truth (no rock positions)."""
    rocks = [(r.id, r.x, r.y) for r in heard.truth.rocks] if heard.truth else []
    return judge(
        heard.detections,
        heard.records,
        heard.labels,
        rocks,
        cfg.found_radius_m,
        cfg.evidence_range_m,
        cfg.evidence_min_pixels,
    )


def rock_score(heard: Heard, cfg: EvaluatorConfig) -> RockScore | None:
    """The paper's score (`scoring.score_rocks`); None without ground truth."""
    if heard.truth is None:
        return None
    v = verdict(heard, cfg)
    points = [detection_point(d) for d in v.scored]
    seen = v.seen if cfg.evidence_view == "match" else None
    return score_rocks(rocks_from_truth(heard.truth), points, cfg.found_radius_m, seen)


def strict_score(heard: Heard, cfg: EvaluatorConfig) -> tuple[StrictScore | None, ViewCounts]:
    """The strict score (`scoring.score_strict`) with the view of every strict-false
    detection (`scoring.classify_false_views`: the body from the odometry where a
    detection's payload does not give it); None without ground truth."""
    if heard.truth is None:
        return None, ViewCounts()
    v = verdict(heard, cfg)
    strict = score_strict(
        rocks_from_truth(heard.truth),
        [detection_point(d) for d in v.scored],
        cfg.strict_radius_m,
        v.seen,
    )
    views = classify_false_views(strict, cfg.identification_range_m, heard.path)
    return strict, views


def figure_view(
    heard: Heard, cfg: EvaluatorConfig, score: RockScore | None, strict: StrictScore | None = None
) -> dict[str, Any]:
    """What the figures show, as the report holds it (`figures.figure_data` reads both);
    with ``strict``, each detection's strict verdict and view and each rock's strict
    finding too."""
    truth, path_of = heard.truth, heard.path
    first = score.first_found_s if score else {}
    strict_first = strict.first_found_s if strict else {}
    strict_dets = strict.detections if strict else []
    kept = downsample_indices(path_of.times, path_of.xy, cfg.path_step_m)
    path = [(path_of.times[i], *path_of.xy[i]) for i in kept]
    return {
        "method": heard.done.method if heard.done is not None else cfg.method,
        "seed": cfg.seed,
        "size_m": truth.size_m if truth else None,
        "found_radius_m": cfg.found_radius_m,
        "regions": [
            {
                "name": r.name,
                "x_min": r.x_min,
                "x_max": r.x_max,
                "y_min": r.y_min,
                "y_max": r.y_max,
            }
            for r in (truth.regions if truth else [])
        ],
        "path": {
            "t_s": _rounded([p[0] for p in path]),
            "x": _rounded([p[1] for p in path]),
            "y": _rounded([p[2] for p in path]),
            "s_m": _rounded([path_of.cumulative_m[i] for i in kept]),
        },
        "detections": [
            {
                "image_id": d.detection.image_id,
                "time_s": d.detection.time_s,
                "label": d.detection.label,
                "confidence": d.detection.confidence,
                "x": d.detection.x,
                "y": d.detection.y,
                "status": d.status,
                "rock_id": d.rock_id,
                "distance_m": d.distance_m,
                "label_correct": d.label_correct,
            }
            | (
                {"strict": strict_dets[k].verdict, "view": strict_dets[k].view}
                if k < len(strict_dets)
                else {}
            )
            for k, d in enumerate(score.detections if score else [])
        ],
        "rocks": [
            {
                "id": r.id,
                "x": r.x,
                "y": r.y,
                "kind": r.kind,
                "found": r.id in first,
                "first_found_s": first.get(r.id),
            }
            | (
                {
                    "found_strict": r.id in strict_first,
                    "first_found_strict_s": strict_first.get(r.id),
                }
                if strict is not None
                else {}
            )
            for r in (rocks_from_truth(truth) if truth else [])
        ],
    }


def rejected(
    heard: Heard, v: Verdict, labels: list[tuple[ImageLabel, str]]
) -> dict[str, Any]:
    """What did not count, each with its reason (`evidence.REASONS`)."""
    return {
        "detections": [
            {
                "image_id": d.image_id,
                "time_s": d.time_s,
                "label": d.label,
                "position": None if d.position is None else list(d.position),
                "reason": reason,
            }
            for d, reason in v.rejected
        ],
        "image_labels": [
            {"image_id": m.image_id, "time_s": m.time_s, "label": m.label, "reason": reason}
            for m, reason in labels
        ],
        "summaries": list(heard.rejected_summaries),
        "reasons": dict(REASONS),
    }


def assemble(
    heard: Heard,
    cfg: EvaluatorConfig,
    score: RockScore | None,
    strict: tuple[StrictScore | None, ViewCounts],
    complete: bool,
    *,
    clock_s: float,
    series: tuple[dict[str, Any], dict[str, Any]],
    figures: Sequence[str],
    snapshots: Sequence[dict[str, Any]],
    history_missing: Sequence[str],
    run: dict[str, Any],
    wall_s: float,
) -> dict[str, Any]:
    """The mission report; ``score`` (`rock_score`) is None without ground truth, ``strict``
    is `strict_score`'s. ``clock_s``: the mission clock [s] (the mission time when no summary
    came); ``series``: `series.metric_series`; ``figures``, ``snapshots``: what was drawn and
    saved; ``run``: the run's metadata."""
    done, status = heard.done, heard.status
    tm = cfg.time_model
    method = done.method if done is not None else cfg.method
    judged = verdict(heard, cfg)
    image_labels, refused_labels = valid_labels(heard.labels, heard.records)
    if image_labels:
        predicted, label_source = image_labels, "image_labels"
    else:
        predicted = labels_from_detections(
            heard.image_truth, [detection_point(d) for d in judged.scored]
        )
        label_source = "detections-fallback"
    labels = image_label_accuracy(heard.image_truth, predicted)
    images = len(heard.image_truth) or (done.images if done else 0)
    mission_s = done.time_s if done is not None else clock_s
    coarse = done.coarse_replans if done else (status.coarse_replans if status else 0)
    fine = done.fine_replans if done else (status.fine_replans if status else 0)
    planning_s = done.planning_s if done is not None else None  # as charged, every plan
    imaging_s = images * tm.capture_classify_s
    driving_s = heard.path.length_m / tm.drive_speed_m_s
    other = mission_s - driving_s - imaging_s - planning_s if planning_s is not None else None
    strictly, views = strict
    view = figure_view(heard, cfg, score, strictly)
    metrics, metrics_info = series
    rep: dict[str, Any] = {
        "complete": complete,
        # ran its whole length (else the executive stopped it, and says why: end_reason)
        "outcome": outcome(done),
        "method": method,
        "seed": cfg.seed,
        "minutes": cfg.minutes,
        "mission_time_s": mission_s,
        "end_reason": done.reason if done else None,
        "rocks_total": score.rocks_total if score else None,
        "rocks_found": score.rocks_found if score else None,
        "fraction_found": score.fraction_found if score else None,
        "rocks_found_one_to_one": score.found_one_to_one if score else None,
        "found_radius_m": cfg.found_radius_m,
        "found_rock_ids": score.found_ids if score else [],
        "false_detections": score.false_detections if score else None,
        "unlocalised_detections": score.unlocalised if score else None,
        "rocks_found_strict": strictly.rocks_found if strictly else None,
        "fraction_found_strict": strictly.fraction_found if strictly else None,
        "rocks_found_1m": strictly.found_position_only if strictly else None,
        "strict_radius_m": cfg.strict_radius_m,
        "false_detections_strict": strictly.false_detections if strictly else None,
        "misclassified_detections": strictly.misclassified if strictly else None,
        "false_detections_by_view": strictly.by_view() if strictly else None,
        "strict_info": {
            "rule": f"each rock matched one-to-one (maximum bipartite matching) to a "
            f"detection of its class within {cfg.strict_radius_m:g} m in the ground plane; "
            f"rocks_found_1m: the same with position only; false: no rock of any class "
            f"within {cfg.strict_radius_m:g} m; misclassified: within it of rocks of "
            "another class only",
            "views": "of the strict-false localised detections: body: the ray from the "
            f"camera meets the rover's body box (margin {BODY_MARGIN_M:g} m) or within "
            f"{BODY_NEAR_M:g} m of the body centre in the ground plane; else sky_horizon: "
            f"farther than {cfg.identification_range_m:g} m from the camera or the ray's "
            f"world pitch above {HORIZON_PITCH_DEG:g} deg; else terrain",
            "body_from_payload": views.from_payload,
            "body_from_odometry": views.from_odometry,
            "body_unknown": views.unknown,
            "no_camera": views.no_camera,
        },
        "detections_total": len(judged.scored),
        "detection_label_correct": (
            sum(1 for d in score.detections if d.label_correct) if score else None
        ),
        "path_length_m": heard.path.length_m,
        "odometer_m": heard.odometer_m,
        "odometry_samples": len(heard.path.times),
        "images": images,
        "images_executive": done.images if done else (status.images if status else None),
        "image_label_accuracy": labels.accuracy,
        "image_label_source": label_source,
        "image_labels_scored": labels.scored,
        "image_labels_missing": labels.missing_prediction,
        "image_label_confusion": labels.confusion,
        "coarse_replans": coarse,
        "fine_replans": fine,
        "coarse_steps": done.coarse_steps if done else (status.coarse_step if status else None),
        "plans_adopted": len(heard.plan_events),
        "map_events": dict(heard.map_events),
        "time_breakdown_s": {
            "note": "driving = path / cruise speed, an estimate (driving_odometry: time "
            "between odometry samples that moved); imaging = images x the time model's "
            "charge; planning = the mission time the executive charged for its plans "
            "(MissionDone.planning_s; none before the mission is done); other = slews, "
            "turns and the rest",
            "driving": driving_s,
            "driving_odometry": heard.path.moving_s,
            "imaging": imaging_s,
            "planning": planning_s,
            "other": other,
        },
        "ergodic_metric": (metrics.get("ergodic_metric") or [None])[-1],
        "imaged_area_m2": (metrics.get("imaged_area_m2") or [None])[-1],
        "roi_coverage": {k: v[-1] for k, v in metrics.get("roi_coverage", {}).items()},
        "wall_s": wall_s,
        "figures": list(figures),
        "snapshots": list(snapshots),
        "size_m": view["size_m"],
        "regions": view["regions"],
        "detections": view["detections"],
        "rocks": view["rocks"],
        "path": view["path"],
        "series": metrics,
        "series_info": metrics_info,
        "history_missing": list(history_missing),
        "run": run,
        "rejected": rejected(heard, judged, refused_labels),
    }
    return rep


def summary(report: dict[str, Any]) -> str:
    """The one line the service logs for a scored mission."""
    views = report["false_detections_by_view"] or {}
    return (
        f"found {report['rocks_found']}/{report['rocks_total']} rocks (strict, "
        f"{report['strict_radius_m']:g} m and class: {report['rocks_found_strict']}), "
        f"{report['false_detections']} false detections (strict: "
        f"{report['false_detections_strict']}; sky/horizon {views.get('sky_horizon', 0)}, "
        f"body {views.get('body', 0)}, terrain {views.get('terrain', 0)}; "
        f"{report['misclassified_detections']} misclassified), "
        f"path {report['path_length_m']:.1f} m"
    )
