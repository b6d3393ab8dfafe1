"""The benchmarks' common report shape and ratio helper (deploy/benchmarks/report.py)."""

from __future__ import annotations

import math

import pytest

from deploy.benchmarks.report import goal_met, ratio, report


def test_ratio_is_project_over_raw_and_met_follows_the_goal() -> None:
    r = ratio(3.0, 2.0, "<= 1.3")  # 1.5x slower than the floor
    assert r["value"] == pytest.approx(1.5)
    assert r["goal"] == "<= 1.3"
    assert r["met"] is False
    assert ratio(2.4, 2.0, "<= 1.3")["met"] is True  # 1.2
    assert ratio(60_000.0, 100_000.0, ">= 0.6")["met"] is True  # exactly on the bound
    assert ratio(59_000.0, 100_000.0, ">= 0.6")["met"] is False


def test_goal_bounds_are_inclusive_and_nan_never_meets() -> None:
    assert goal_met(1.3, "<= 1.3")
    assert goal_met(0.6, ">=0.6")
    assert not goal_met(1.3000001, "<= 1.3")
    assert not goal_met(float("nan"), "<= 1.3")
    assert not goal_met(float("nan"), ">= 0.6")


def test_zero_raw_gives_nan_not_a_met_goal() -> None:
    r = ratio(1.0, 0.0, ">= 0.5")
    assert math.isnan(r["value"])
    assert r["met"] is False


def test_a_goal_must_be_a_bound() -> None:
    with pytest.raises(ValueError):
        goal_met(1.0, "1.3")
    with pytest.raises(ValueError):
        ratio(1.0, 1.0, "< 1.3")


def test_report_has_the_common_shape() -> None:
    rep = report("sim", {"capture_ms": 12.0}, {"render_ms": 10.0},
                 {"capture_over_render": ratio(12.0, 10.0, "<= 1.1")})
    assert set(rep) == {"part", "figures", "raw", "ratios", "details"}
    assert rep["part"] == "sim"
    assert rep["ratios"]["capture_over_render"]["value"] == pytest.approx(1.2)
    assert rep["ratios"]["capture_over_render"]["met"] is False
    with pytest.raises(ValueError):
        report("sim", {}, {}, {"bad": {"value": 1.0}})


def test_peak_memory_names_a_deployment_process_by_its_module() -> None:
    from deploy.benchmarks.mission import process_name

    assert process_name(["/v/bin/python", "-u", "-m", "services.perception", "--x"]) == "perception"
    assert process_name(["/v/bin/python", "-u", "-m", "sim_bridge"]) == "sim_bridge"
    assert process_name(["/v/bin/python", "deploy/up.py", "--quiet"]) == "up"
