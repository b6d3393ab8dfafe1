"""The launcher's log reader: bounded memory, cut lines, escaped control characters."""

from __future__ import annotations

from deploy.launcher import LineSplitter, ServiceSpec, restart_delay


def test_lines_split_across_chunks_come_out_whole() -> None:
    s = LineSplitter(limit=100)
    assert s.feed(b"hel") == []
    assert s.feed(b"lo\nwor") == ["hello"]
    assert s.feed(b"ld\n\n") == ["world"]  # empty lines are dropped
    assert s.close() == []


def test_a_runaway_line_is_emitted_once_cut_and_the_rest_dropped() -> None:
    s = LineSplitter(limit=10)
    out = s.feed(b"a" * 25)
    assert out == ["a" * 10 + " ...[line cut]"]
    assert s.feed(b"a" * 1000) == []  # still the same line: counted, not kept
    assert s.feed(b"aaa\nnext\n") == ["next"]
    assert s._rest == b""


def test_a_long_complete_line_is_cut_with_the_byte_count() -> None:
    assert LineSplitter(limit=4).feed(b"abcdefgh\n") == ["abcd ...[4 bytes cut]"]


def test_control_characters_are_escaped_not_obeyed() -> None:
    (line,) = LineSplitter().feed(b"a\x1b[2Jb\tc\x00d\xff\n")
    assert "\x1b" not in line and "\\x1b[2J" in line and "\t" in line and "\\x00" in line
    assert "\ufffd" in line  # undecodable bytes are replaced


def test_restart_back_off_doubles_to_its_bound() -> None:
    spec = ServiceSpec(name="x", module="m", restart_delay_s=0.5, restart_max_delay_s=3.0)
    assert [restart_delay(spec, k) for k in (1, 2, 3, 4, 5)] == [0.5, 1.0, 2.0, 3.0, 3.0]


def test_the_ros_2_view_runs_only_when_asked_for() -> None:
    from deploy.launcher import Deployment
    from deploy.up import DEFAULT_DEPLOYMENT, select_services

    services = Deployment.load(DEFAULT_DEPLOYMENT).services
    names = [s.name for s in select_services(services, None)]
    assert "ros_bridge" not in names and "executive" in names
    assert "ros_bridge" in [s.name for s in select_services(services, None, ros=True)]
    assert [s.name for s in select_services(services, ["ros_bridge"])] == ["ros_bridge"]
    bridge = next(s for s in services if s.name == "ros_bridge")
    assert not bridge.critical and not any("ros_bridge" in s.start_after for s in services)


def test_the_launcher_vouches_for_the_sessions_it_read_in_its_children_s_logs(tmp_path) -> None:
    """A service's bus logs ``session <zid> as <identity>``; a service started later is told
    those sessions (``--set bus.vouched={...}``), never its own, and only while they run."""
    import types

    from deploy.launcher import SESSION_LINE, ServiceSpec, Supervisor

    line = "12:09:35.558 INFO    bus: session 82d5e9014395629fc4e0a8b652aedb88 as map_server.r1"
    found = SESSION_LINE.search(line)
    assert found is not None and found["zid"] == "82d5e9014395629fc4e0a8b652aedb88"
    assert SESSION_LINE.search("map_server: session is over") is None
    sup = Supervisor(tmp_path, echo=False, vouch=True)
    server = sup.add(ServiceSpec(name="map_server", module="m"), ["m"])
    caller = sup.add(ServiceSpec(name="evaluator", module="e"), ["e"])
    assert sup.vouched_args(caller) == []  # nothing known yet
    server.zid = found["zid"]
    server.proc = types.SimpleNamespace(returncode=None)  # type: ignore[assignment]
    args = sup.vouched_args(caller)
    assert args == ["--set", 'bus.vouched={map_server = "82d5e9014395629fc4e0a8b652aedb88"}']
    assert sup.vouched_args(server) == []  # not its own
    server.proc = types.SimpleNamespace(returncode=1)  # type: ignore[assignment]
    assert sup.vouched_args(caller) == []  # it exited: its session is gone


def test_a_service_on_its_way_out_is_not_called_hung_until_its_exit_grace_ends(tmp_path) -> None:
    """Its heartbeats stop on purpose once it logs ``stopping``: the watchdog waits
    ``EXIT_GRACE_S`` before calling it hung, and only its own ``stopping`` line counts."""
    import types

    from deploy.launcher import EXIT_GRACE_S, STOPPING_LINE, ServiceSpec, Supervisor

    going = STOPPING_LINE.search("12:54:54.895 INFO    evaluator: stopping")
    assert going is not None and going["name"] == "evaluator"
    assert STOPPING_LINE.search("12:54:54.921 INFO    evaluator: stopped (1.0 s wall)") is None
    assert STOPPING_LINE.search("evaluator: stopping the figures early") is None
    sup = Supervisor(tmp_path, echo=False)
    child = sup.add(ServiceSpec(name="evaluator", module="e", watchdog_s=3.0), ["e"])
    child.proc = types.SimpleNamespace(returncode=None)  # type: ignore[assignment]
    child.last_beat = 100.0
    assert sup.silent(child, 104.0) == 4.0  # silent past watchdog_s: hung
    child.stopping_at = 101.0
    assert sup.silent(child, 104.0) is None  # said it is stopping: not hung
    assert sup.silent(child, 101.0 + EXIT_GRACE_S) is None
    assert sup.silent(child, 102.0 + EXIT_GRACE_S) == 1.0 + EXIT_GRACE_S  # and never exited
