"""The terminal's mission progress (deploy.progress) and up.py's deployment filter."""

from __future__ import annotations

import pytest
from rich.console import Console

from common.messages import MissionStatus
from deploy.launcher import ServiceSpec
from deploy.progress import Progress
from deploy.up import without


def _status(t: float, images: int = 10) -> MissionStatus:
    return MissionStatus(time_s=t, method="bl-eto", phase="exploring", coarse_step=4,
                         images=images, detections=2, odometer_m=12.5)


def test_eta_from_the_pace_so_far() -> None:
    p = Progress(minutes=10.0, services=("sim_bridge",))
    assert p.eta_s(100.0) is None  # no pace before the clock moves
    p.tick(0.0, 100.0)
    assert p.eta_s(101.0) is None  # t = 0 is not a pace either
    p.tick(30.0, 102.0)  # the first tick past 0: the pace starts here
    p.tick(150.0, 104.0)  # 120 mission s in 2 wall s: 60x
    assert p.eta_s(104.0) == pytest.approx((600.0 - 150.0) / 60.0)
    p.tick(140.0, 105.0)  # mission time never goes back
    assert p.mission_s == 150.0


def test_plain_line_per_status_and_the_live_view() -> None:
    p = Progress(minutes=90.0, services=("sim_bridge", "executive"))
    assert p.line() == "[mission]   0.0/90 min"
    p.on_status(_status(600.0), 10.0)
    assert p.line().startswith("[mission]  10.0/90 min  exploring step    4  images   10")
    p.liveliness("sim_bridge", True)
    p.liveliness("executive", True)
    p.liveliness("executive", False)
    console = Console(width=120, record=True)
    console.print(p.render(10.0))
    text = console.export_text()
    assert "10.0 / 90 min" in text and "images" in text and "12.5 m" in text
    assert "● sim_bridge" in text and "○ executive" in text


def test_without_the_recorder_nobody_waits_for_it() -> None:
    specs = [
        ServiceSpec(name="recorder", module="services.recorder"),
        ServiceSpec(name="sim_bridge", module="sim_bridge", start_after=["recorder"]),
        ServiceSpec(name="executive", module="services.executive",
                    start_after=["recorder", "sim_bridge"]),
    ]
    left = without(specs, "recorder")
    assert [s.name for s in left] == ["sim_bridge", "executive"]
    assert [s.start_after for s in left] == [[], ["sim_bridge"]]
    assert specs[2].start_after == ["recorder", "sim_bridge"]  # the deployment is not changed
