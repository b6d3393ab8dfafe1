"""The Earth-Mars link's light-time queue: delay, ordering, blackouts (pure logic)."""

from __future__ import annotations

import random

import pytest

from services.link.lighttime import LightTimeQueue, LinkError, merge_windows


def test_message_arrives_one_light_time_later() -> None:
    q = LightTimeQueue(light_time_s=720.0)
    assert q.push(100.0, "k", "hello") == 820.0
    assert q.due(819.999) == []
    assert q.next_due() == 820.0
    (d,) = q.due(820.0)
    assert (d.key, d.payload, d.sent_s, d.deliver_s) == ("k", "hello", 100.0, 820.0)
    assert len(q) == 0 and q.next_due() is None and q.delivered == 1


def test_sent_before_mission_start_arrives_at_zero() -> None:
    q = LightTimeQueue(light_time_s=720.0)
    assert q.push(-720.0, "prior", 1) == 0.0
    assert q.push(-2000.0, "older", 2) == 0.0  # never before mission start
    assert q.push(-600.0, "late", 3) == 120.0
    assert [d.payload for d in q.due(0.0)] == [1, 2]


def test_release_in_arrival_order_fifo_on_ties() -> None:
    q = LightTimeQueue(light_time_s=10.0)
    for i, t in enumerate([5.0, 1.0, 3.0, 1.0, 5.0]):
        q.push(t, "k", i)
    got = q.due(100.0)
    assert [d.payload for d in got] == [1, 3, 2, 0, 4]
    assert [d.deliver_s for d in got] == sorted(d.deliver_s for d in got)


def test_partial_release() -> None:
    q = LightTimeQueue(light_time_s=60.0)
    for t in (0.0, 10.0, 20.0):
        q.push(t, "k", t)
    assert [d.payload for d in q.due(75.0)] == [0.0, 10.0]
    assert q.next_due() == 80.0


def test_blackout_hold_delivers_after_window_end() -> None:
    q = LightTimeQueue(light_time_s=100.0, blackouts=[(50.0, 200.0)], policy="hold")
    assert q.push(49.9, "k", "before") == pytest.approx(149.9)
    assert q.push(50.0, "k", "start") == 300.0  # window is [start, end)
    assert q.push(150.0, "k", "inside") == 300.0
    assert q.push(200.0, "k", "end") == 300.0
    assert [d.payload for d in q.due(300.0)] == ["before", "start", "inside", "end"]


def test_blackout_drop_loses_messages() -> None:
    q = LightTimeQueue(light_time_s=100.0, blackouts=[(50.0, 200.0)], policy="drop")
    assert q.push(60.0, "k", "lost") is None
    assert q.push(200.0, "k", "kept") == 300.0
    assert q.dropped == 1 and len(q) == 1


def test_overlapping_windows_merge() -> None:
    assert merge_windows([(30, 40), (0, 10), (5, 20), (20, 25)]) == [(0, 25), (30, 40)]
    q = LightTimeQueue(light_time_s=1.0, blackouts=[(0, 10), (10, 20)])
    assert q.push(5.0, "k", 0) == 21.0  # held through both windows, not released at 10


@pytest.mark.parametrize(
    "kwargs",
    [
        {"light_time_s": -1.0},
        {"blackouts": [(10.0, 10.0)]},
        {"blackouts": [(1.0,)]},
        {"policy": "later"},
    ],
)
def test_bad_parameters_raise(kwargs: dict) -> None:
    with pytest.raises(LinkError):
        LightTimeQueue(**kwargs)


def test_bounded_queue() -> None:
    q = LightTimeQueue(light_time_s=1.0, max_in_flight=2)
    q.push(0.0, "k", 0)
    q.push(0.0, "k", 1)
    with pytest.raises(LinkError):
        q.push(0.0, "k", 2)


@pytest.mark.parametrize("seed", range(10))
def test_random_traffic_every_message_delivered_once_at_its_time(seed: int) -> None:
    rng = random.Random(seed)
    light = rng.uniform(300.0, 1200.0)
    windows = [
        (a, a + rng.uniform(10.0, 500.0)) for a in sorted(rng.uniform(0, 5000) for _ in range(3))
    ]
    q = LightTimeQueue(light_time_s=light, blackouts=windows)
    sent = {}
    for i in range(200):
        t = rng.uniform(-1000.0, 6000.0)
        sent[i] = q.push(t, "k", i)
    got: list = []
    now = 0.0
    while len(q):
        now += rng.uniform(0.0, 400.0)
        batch = q.due(now)
        assert all(d.deliver_s <= now for d in batch)
        got.extend(batch)
    assert sorted(d.payload for d in got) == list(range(200))
    assert [d.deliver_s for d in got] == sorted(d.deliver_s for d in got)
    for d in got:
        assert d.deliver_s == sent[d.payload]
        window = q.blackout_at(d.sent_s)
        t_tx = d.sent_s if window is None else window[1]
        assert d.deliver_s == pytest.approx(max(0.0, t_tx + light))
        assert q.blackout_at(t_tx) is None
