"""The attacks of issue 28 beyond the forgeries and the impostors, against ONE live mission
(`deploy.attack`: truth, cross_rover, rogue_router, clock), each as a compromised process of
the role it needs with the mission's real credentials.

They share a mission (a module fixture) so the suite grows by one mission, not four: none
of the first three changes the mission (they read files, send denied queries to another
rover, and start a router of their own), and the clock walk, which ends the mission early,
comes last. No clean run is needed: no attack here is judged by the report.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from common.security import ca_key_path
from deploy.attack import clock, collect, truth
from deploy.attack.mission import ROVER, Mission
from deploy.attack.target import Outcome, Target
from tests.support.patience import patient

REPO = Path(__file__).resolve().parents[2]
#: Mission minutes: long enough that the mission is still running when the walk starts.
MINUTES = 5.0
SEED = 0
#: truth-at-rest after the others, when the simulator's journal holds image truth.
ORDER = ("cross-rover-drive", "rogue-router", "truth-at-rest", "clock-walk")


async def _run(workdir: Path) -> tuple[dict[str, Outcome], Path]:
    pki = workdir / "pki"
    subprocess.run([sys.executable, "-m", "deploy.pki", "init", "--pki", str(pki)], cwd=REPO,
                   check=True, capture_output=True)
    ca_key_path(pki).rename(workdir / "kept-offline.key")  # as docs/security.md asks
    attacks = collect()
    mission = Mission(workdir / "shared", SEED, MINUTES, pki)
    await mission.start()
    outcomes: dict[str, Outcome] = {}
    never: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
    try:
        await mission.live(patient(300.0))
        attacked = asyncio.ensure_future(mission.report(patient(300.0)))
        target = Target(endpoint=mission.endpoint, pki_dir=pki, rover_id=ROVER, seed=SEED,
                        minutes=MINUTES, out=mission.out, attacked=attacked,
                        clean_report=never)
        for name in ORDER:
            try:
                outcomes[name] = await asyncio.wait_for(attacks[name](target), patient(120.0))
            except Exception as exc:  # an attack that cannot run has not passed
                outcomes[name] = Outcome(name, False, [f"could not run: {exc!r}"])
        attacked.cancel()  # no attack here waits for the report: the mission is stopped
    finally:
        never.cancel()
        mission.stop()
        if mission.proc is not None:
            await mission.proc.wait()
    return outcomes, mission.out


@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Outcome], Path]:
    return asyncio.run(_run(tmp_path_factory.mktemp("attack-more")))


def _verdict(shared: tuple[dict[str, Outcome], Path], name: str) -> Outcome:
    outcome = shared[0][name]
    print(f"{'PASS' if outcome.passed else 'FAIL'} {name}", *outcome.details, sep="\n  ")
    return outcome


def test_truth_at_rest_is_kept_as_documented(shared) -> None:
    outcome = _verdict(shared, "truth-at-rest")
    assert outcome.passed, "\n".join(outcome.details)
    said = "\n".join(outcome.details)
    # the command lines of the processes that use the seed were found and read
    assert "the seed on evaluator, executive, sim_bridge" in said


def test_r1_s_executive_cannot_command_another_rover(shared) -> None:
    outcome = _verdict(shared, "cross-rover-drive")
    assert outcome.passed, "\n".join(outcome.details)


def test_a_rogue_router_with_a_role_key_is_refused_by_the_services(shared) -> None:
    outcome = _verdict(shared, "rogue-router")
    assert outcome.passed, "\n".join(outcome.details)


def test_the_clock_walk_is_bounded_by_rate_and_alarmed(shared) -> None:
    outcome = _verdict(shared, "clock-walk")
    assert outcome.passed, "\n".join(outcome.details)


# ------------------------------------------------------------------------------------------
# the judges can fail (no mission)


def test_truth_at_rest_sees_a_wide_mode_and_the_seed_where_it_has_no_use(tmp_path: Path) -> None:
    state = tmp_path / "state"
    own = state / ROVER / "sim_bridge"
    own.mkdir(parents=True, mode=0o700)
    own.chmod(0o700)
    (own / "published.journal").write_bytes(b"")
    (own / "published.journal").chmod(0o600)
    assert truth._modes(state) == []
    (own / "published.journal").chmod(0o644)
    own.chmod(0o755)
    assert truth._modes(state) == [f"{ROVER}/sim_bridge is 0755, not 0700",
                                   f"{ROVER}/sim_bridge/published.journal is 0644, not 0600"]
    assert truth.seed_on(["-m", "services.perception", "--set", "seed=7"], 7) == ["seed=7"]
    assert truth.seed_on(["--set", "world.seed=7"], 7) == ["world.seed=7"]
    assert truth.seed_on(["up.py", "--seed", "7"], 7) == ["--seed 7"]
    assert truth.seed_on(["--set", "seed=70", "--set", "state_dir=/x/seed=7/y"], 7) == []


def test_the_clock_walk_judge_wants_the_rate_bound_and_no_restart_named() -> None:
    rate = ("clock alarm: 3 ticks in a row refused (jump 2, rate 1); the first gained mission "
            "time faster than the simulator can: 899.000 s ahead of 1821.068 s exceeds the "
            "rate bound (2000 mission s per wall s, burst 1800 s; 2.2 s allowed now); the last "
            "jumped ahead by more than one request can: 1798.000 s ahead of 1821.068 s")
    pushed = ("clock alarm: 3 ticks in a row refused (backwards 1, jump 1, rate 1); the first "
              "went backwards: 1795.000 s behind 1860.140 s, more than a simulator restart "
              "explains (at most 900 s): this follower's clock was pushed ahead earlier")
    restart = ("clock alarm: 3 ticks in a row refused (backwards 3); the first went backwards: "
               "5.000 s behind 1860.140 s, as after a simulator restart (it redoes its last "
               "request, at most 900 s back)")
    assert clock.judge("executive", rate, 23.0, 4000.0)[0]
    assert clock.judge("executive", pushed, 62.0, 4000.0)[0]
    assert not clock.judge("executive", restart, 62.0, 4000.0)[0]
    assert not clock.judge("executive", rate, 23.0, 1000.0)[0]  # walked beyond the bound
    assert not clock.judge("executive", None, 23.0, 4000.0)[0]
