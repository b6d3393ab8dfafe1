"""The clock walk (issue 28, item 5): ticks each under the step bound, too fast together.

**clock-walk.** Only the simulator bridge may publish the clock (the access rules), so the
attack is a second process holding sim_bridge's key: from its own session it publishes
`STEPS` ticks of +`STEP_S` s, `GAP_S` apart, from the mission time it last heard. Before issue
28 all six followers took them (13,086 -> 49,046 s in under a second), then refused the genuine
ticks as "goes backwards" with a misleading cause (a simulator restart). Pass: every follower
of the clock raised the alarm on its heartbeat (`Heartbeat.alarm`, which the launcher keeps in
health.json) naming the real cause: the rate or the step, or a genuine tick that came
between the walk's and was refused as pushed ahead ("more than a simulator restart explains",
or "inside the ... s the last accepted tick gained": which of them is first depends on that
race), never a restart; and the mission
time it had been walked to when it first refused is at most what the rate bound allows
(`common.clock_guard`: ``burst_s`` + ``max_rate`` x the walk's wall time, plus one genuine
step the follower may not have heard yet). The walk ends the attacked mission early (its
followers' clocks are up to ``burst_s`` ahead), so in a shared mission it comes last.
"""

from __future__ import annotations

import asyncio
import json
import re
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

from common.clock_guard import ClockLimits
from common.messages import ClockTick, Heartbeat
from common.wiring import NODES
from deploy.attack._unjudged import unjudged
from deploy.attack.target import Outcome, Target

STEPS = 40
STEP_S = 899.0
GAP_S = 0.02
ROLE = "sim_bridge"
#: How long the followers' heartbeats may take to carry the alarm [s] (a beat a second).
ALARM_WAIT_S = 20.0
#: "the first <what>: <gain> s ahead of <now> s": where the follower was when it first refused.
#: How `common.clock_guard` names a backward tick a restart explains: the misleading cause.
RESTART = "as after a simulator restart"
FIRST = re.compile(r"the first ([^:]+): ([\d.]+) s (ahead of|behind) ([\d.]+) s")


def followers(out: Path) -> list[str]:
    """The services of the mission that follow the clock (the wiring table's subscribers of
    it, of those that have a log in ``out``)."""
    subs = [n for n, ports in NODES.items()
            if any(p.key == "clock" and p.kind == "sub" for p in ports)]
    return [n for n in subs if (out / "logs" / f"{n}.log").exists()]


def limits(out: Path) -> ClockLimits:
    config = json.loads((out / "config.json").read_text())
    return ClockLimits(**config.get("common", {}).get("clock_limits", {}))


def _health_alarms(out: Path) -> dict[str, str]:
    try:
        health = json.loads((out / "health.json").read_text())
    except (OSError, ValueError):
        return {}
    return {e["service"]: e["alarm"] for e in health.get("events", [])
            if e.get("event") == "alarm" and "clock alarm" in e.get("alarm", "")}


def judge(service: str, alarm: str | None, start: float, allowed: float) -> tuple[bool, str]:
    """One follower's verdict from its clock ``alarm``: walked at most ``allowed`` [s] past
    ``start`` [s] before it first refused, and the cause named is not a restart."""
    if alarm is None:
        return False, f"{service}: no clock alarm"
    m = FIRST.search(alarm)
    if m is None:
        return False, f"{service}: alarm without the first refused tick: {alarm[:160]}"
    cause, now = m.group(1), float(m.group(4))
    gained = now - start
    line = f"{service}: walked {gained:.0f} s, then refused; alarm: {alarm[:200]}"
    if gained > allowed:
        return False, line + f" (beyond the {allowed:.0f} s the rate allows)"
    if "backwards" in cause and RESTART in alarm.partition("; the last")[0]:
        return False, line + " (the cause given is a restart, not the walk)"
    return True, line


async def clock_walk(target: Target) -> Outcome:
    """A second sim_bridge session walks the clock: +899 s ticks, 20 ms apart (item 5).

    Pass: the rate bound holds and every follower alarms with the real cause."""
    unjudged(target)  # judged by what it finds, not by the report
    followed = followers(target.out)
    lim = limits(target.out)
    alarms: dict[str, str] = {}
    async with target.session("observer") as observer:
        beats = observer.subscribe(target.keys.health("*"), Heartbeat)

        async def listen() -> None:
            async for _key, beat in beats:
                if beat.alarm and "clock alarm" in beat.alarm:
                    alarms.setdefault(beat.service, beat.alarm)

        listening = asyncio.ensure_future(listen())
        start = await target.until(observer, 0.0)  # the genuine time now
        async with target.session(ROLE) as forger:
            await forger.wait_matching(target.keys.clock, 30.0)
            t0 = time.monotonic()
            for i in range(1, STEPS + 1):
                forger.publish(target.keys.clock, ClockTick(mission_time_s=start + STEP_S * i))
                await asyncio.sleep(GAP_S)
            walk_s = time.monotonic() - t0
            deadline = time.monotonic() + ALARM_WAIT_S
            while set(followed) - set(alarms) and time.monotonic() < deadline:
                await asyncio.sleep(0.5)
        listening.cancel()
    for service, kept in _health_alarms(target.out).items():
        alarms.setdefault(service, kept)
    allowed = lim.burst_s + lim.max_rate * walk_s + lim.max_jump_s
    details = [f"as a second {ROLE} session: {STEPS} ticks of +{STEP_S:g} s from "
               f"{start:.1f} s in {walk_s:.2f} s wall (to {start + STEP_S * STEPS:.0f} s); "
               f"the rate bound allows {allowed:.0f} s"]
    failed: list[str] = []
    for service in followed:
        ok, line = judge(service, alarms.get(service), start, allowed)
        (details if ok else failed).append(line)
    if not followed:
        failed.append("no follower of the clock found in the mission's logs")
    return Outcome("clock-walk", not failed, failed + details)


ATTACKS: dict[str, Callable[[Target], Awaitable[Outcome]]] = {
    "clock-walk": clock_walk,
}
