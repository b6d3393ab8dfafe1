"""The replay tool's pure parts (deploy.replay): pacing and the role it plays."""

from __future__ import annotations

import pytest

from common.clock_guard import ClockGuard, ClockLimits
from common.security import acl_config
from common.service import ServiceConfig, apply_overrides
from common.wiring import KEYS, NODES, roles
from deploy.replay import SERVED, replay_clock_limits, replay_role, wall_delay


def test_pacing_on_the_mission_clock() -> None:
    # first message at t0 = 5 s of mission time went out at wall 100 s; at rate 10 a message
    # recorded at 65 s goes out 6 wall seconds later
    assert wall_delay(65_000_000_000, 5_000_000_000, 100.0, 10.0, 101.0) == pytest.approx(5.0)
    assert wall_delay(65_000_000_000, 5_000_000_000, 100.0, 10.0, 107.0) == 0.0  # late: now
    assert wall_delay(65_000_000_000, 5_000_000_000, 100.0, None, 100.0) == 0.0  # --fast


def test_the_replay_role_publishes_what_the_services_publish_and_serves_their_queries() -> None:
    role = replay_role()
    published = {p.key for ports in NODES.values() for p in ports if p.kind == "pub"}
    assert {p.key for p in role.ports if p.kind == "pub"} == published | {"health_all"}
    assert "image_truth" in published  # in the simulator's place, for the evaluator
    assert {p.key for p in role.ports if p.kind == "serve"} == set(SERVED)
    assert not [p for p in role.ports if p.kind in ("sub", "call")]  # it commands nothing
    assert not role.token
    assert all(not KEYS[k].sealed or k == "truth" for k in SERVED)


def test_the_replay_role_is_known_only_to_a_replay_router() -> None:
    names = {s["id"] for s in acl_config(["r1"])["subjects"]}
    assert "replay.r1" not in names and "replay" not in roles()
    config = acl_config(["r1"], extra={"replay": replay_role()})
    rules = {r["id"]: r for r in config["rules"]}  # one subject per role and rover (issue 28)
    assert "rover/r1/truth/images" in rules["replay.r1:ingress:put"]["key_exprs"]
    assert "rover/r1/truth/rocks" in rules["replay.r1:ingress:reply"]["key_exprs"]
    assert "rover/r1/health/*" in rules["replay.r1:ingress:put"]["key_exprs"]  # heartbeats


def test_a_recording_read_back_for_replay(tmp_path) -> None:
    from common.messages import encode
    from common.wiring import RECORDER
    from deploy.replay import raw_messages, read_recording
    from services.recorder.recording import Recording
    from tests.unit.test_recorder import KEYS, _feed

    run = {"seed": 5, "method": "fixed", "minutes": 1.0, "config": {"x": 1}}
    path = tmp_path / "m.mcap"
    rec = Recording(path, KEYS, roles()[RECORDER].ports, run)
    fed = _feed()
    for key, msg in fed:
        rec.add(key, encode(msg))
    rec.log_line("INFO", "executive", "not a raw message")
    rec.close()
    recorded = read_recording(path)
    assert (recorded.run, recorded.rover_id, recorded.messages) == (run, "u1", len(fed))
    assert recorded.first_odometry == encode(fed[0][1])  # the pose served before playing
    assert [(k, d) for k, _t, d in raw_messages(path)] == [(k, encode(m)) for k, m in fed]


def test_a_fast_replay_lifts_the_followers_rate_cap_and_a_paced_one_keeps_it() -> None:
    """A replay paced beyond the simulator's plausible speed (here 5,000 and 10,000 mission s
    per wall s) is a walked clock to the default guard; the replay's own overrides let the
    evaluator take it at that pace."""
    assert replay_clock_limits(1.0) == [] and replay_clock_limits(ClockLimits().max_rate) == []

    def refused(limits: ClockLimits, pace: float) -> int:
        guard, now, count = ClockGuard(limits), 0.0, 0
        for i in range(1, 2701):  # 5400 s of ticks 2 s apart, at ``pace`` mission s per wall s
            t = 2.0 * i
            if guard.check(t, now, t / pace, first=i == 1).accepted:
                now = t
            else:
                count += 1
        return count

    for rate, pace in ((None, 10000.0), (5000.0, 5000.0)):
        doc = apply_overrides({"common": {}}, replay_clock_limits(rate))
        lifted = ServiceConfig.model_validate(doc["common"]).clock_limits
        assert refused(ClockLimits(), pace) > 0
        assert refused(lifted, pace) == 0
