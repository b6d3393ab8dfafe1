"""Coarse and fine planner services over a real router: plans, warm start, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.bus import Bus
from common.keys import RoverKeys
from common.messages import CoarsePlanReply, CoarsePlanRequest, FinePlanReply, FinePlanRequest
from common.readiness import wait_ready
from common.requests import RemoteError

KEYS = RoverKeys("plan1")


def _two_region_map() -> np.ndarray:
    phi = np.ones((100, 100))
    phi[10:30, 60:80] *= 50
    phi[70:90, 10:30] *= 50
    return phi


async def test_coarse_planner_service(bus: Bus, start_service) -> None:
    proc = start_service("services.coarse_planner", rover_id="plan1")
    assert not await wait_ready(bus, KEYS, ["coarse_planner"], 60), proc.log()
    phi = _two_region_map()
    first = await bus.request(
        KEYS.coarse_plan, CoarsePlanRequest(phi=phi, start=(50, 50, 0)), CoarsePlanReply, timeout=60
    )
    assert first.states.shape == (49, 3) and first.controls.shape == (48, 2)
    assert np.allclose(first.states[0], [50, 50, 0])
    assert np.all((first.states[:, :2] >= 0) & (first.states[:, :2] <= 100))
    x1, y1, h1 = first.states[1]
    warm = await bus.request(
        KEYS.coarse_plan,
        CoarsePlanRequest(phi=phi, start=(x1, y1, h1), steps_executed=1),
        CoarsePlanReply,
        timeout=60,
    )
    assert warm.iterations < first.iterations
    with pytest.raises(RemoteError, match=r"(?i)nan|finite"):
        bad = phi.copy()
        bad[3, 3] = np.nan
        await bus.request(
            KEYS.coarse_plan,
            CoarsePlanRequest.model_construct(phi=bad, start=(50, 50, 0), steps_executed=0),
            CoarsePlanReply,
        )
    with pytest.raises(RemoteError, match=r"(?i)shape"):
        await bus.request(
            KEYS.coarse_plan,
            CoarsePlanRequest(phi=np.ones((10, 10)), start=(50, 50, 0)),
            CoarsePlanReply,
        )
    with pytest.raises(RemoteError, match=r"(?i)outside|workspace"):
        await bus.request(
            KEYS.coarse_plan, CoarsePlanRequest(phi=phi, start=(150, 50, 0)), CoarsePlanReply
        )
    assert proc.proc.poll() is None


async def test_fine_planner_service(bus: Bus, start_service) -> None:
    proc = start_service("services.fine_planner", rover_id="plan1")
    assert not await wait_ready(bus, KEYS, ["fine_planner"], 60), proc.log()
    phi_f = np.ones((270, 180))
    phi_f[:, 40:90] *= 500  # below the horizon
    reply = await bus.request(
        KEYS.fine_plan, FinePlanRequest(phi=phi_f, start=(0.0, 0.0)), FinePlanReply, timeout=30
    )
    assert reply.states.shape == (5, 2)
    assert np.all(np.abs(reply.states[:, 0]) < math.radians(135))
    rest = await bus.request(
        KEYS.fine_plan,
        FinePlanRequest(phi=phi_f, start=tuple(reply.states[1]), steps=3, visited=reply.states[:2]),
        FinePlanReply,
        timeout=30,
    )
    assert rest.states.shape == (3, 2)
    with pytest.raises(RemoteError):
        await bus.request(
            KEYS.fine_plan,
            FinePlanRequest.model_construct(phi=-phi_f, start=(0.0, 0.0), steps=5, visited=None),
            FinePlanReply,
        )
    assert proc.proc.poll() is None
