"""The typed ports (`common.wiring.Node` rows: ``ExecutivePorts.pose`` ...) agree with `NODES`,
the services use them, and mypy refuses a wrong message for a port.

mypy checks the types a service passes through a port; these tests check what mypy cannot:
that a port a service's shell names is one of its own row (with the same types), and that the
shells no longer name their ports by string.
"""

from __future__ import annotations

import ast
import importlib
import inspect
from pathlib import Path
from types import ModuleType

import pytest

import common.wiring as wiring
from common.keys import RoverKeys
from common.messages import (
    ClockTick,
    Detection,
    DetectionUpdate,
    DriveRequest,
    GroundImaged,
    RoverState,
)
from common.service import Service
from common.wiring import (
    NODES,
    TABLE,
    Call,
    ExecutivePorts,
    MapServerPorts,
    Node,
    PerceptionPorts,
    Port,
    Pub,
    Serve,
    Sub,
)
from tests.support.service_classes import service_classes

REPO = Path(__file__).resolve().parents[2]
METHODS = ("call", "publish", "subscribe", "serve")
#: Shells still on the string API (none).
STRING_API: set[str] = set()


def test_the_rows_are_the_table() -> None:
    """One `Node` class per service of `NODES`, in order; each attribute names its port's key
    and carries the typed class of its kind."""
    assert [n.service for n in TABLE] == list(NODES)
    kinds = {"pub": Pub, "sub": Sub, "serve": Serve, "call": Call}
    for node in TABLE:
        assert node.row() == NODES[node.service]
        for attr, port in vars(node).items():
            if isinstance(port, Port):
                assert attr == (port.key if port.kind != "watch" else "alive")
                if port.kind in kinds:
                    assert type(port) is kinds[port.kind], (node.__name__, attr)


def test_an_attribute_that_names_another_key_is_refused() -> None:
    with pytest.raises(ValueError, match="names the port"):

        class Bad(Node, service="bad"):
            pose = wiring.call("drive", DriveRequest, DriveRequest)

    assert "bad" not in NODES


def _node_aliases(tree: ast.Module) -> dict[str, type[Node]]:
    """Names a module binds to `Node` rows (``from common.wiring import ExecutivePorts as P``)."""
    out = {}
    for stmt in ast.walk(tree):
        if isinstance(stmt, ast.ImportFrom) and stmt.module == "common.wiring":
            for alias in stmt.names:
                obj = getattr(wiring, alias.name, None)
                if isinstance(obj, type) and issubclass(obj, Node) and obj is not Node:
                    out[alias.asname or alias.name] = obj
    return out


def ports_used(source: str) -> list[tuple[int, str, Port]]:
    """Every typed port a module's source names: (line, ``Row.attr``, the port)."""
    tree = ast.parse(source)
    aliases = _node_aliases(tree)
    used = []
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
        ):
            row = aliases[node.value.id]
            port = getattr(row, node.attr, None)
            assert isinstance(port, Port), f"line {node.lineno}: {row.__name__}.{node.attr}"
            used.append((node.lineno, f"{row.__name__}.{node.attr}", port))
    return used


def undeclared(source: str, service: str) -> list[str]:
    """The typed ports a shell names that its row of `NODES` does not declare (same kind, key
    and types: `Port` equality)."""
    return [f"line {n}: {name}" for n, name, p in ports_used(source) if p not in NODES[service]]


def string_ports(source: str) -> list[str]:
    """Calls ``<x>.call("key", ...)`` (and publish, subscribe, serve) naming a port by string."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr in METHODS
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            out.append(f"line {node.lineno}: .{node.func.attr}({node.args[0].value!r})")
    return out


def _shells() -> list[tuple[ModuleType, str]]:
    """The modules of the services of `NODES` and the service each runs."""
    return [
        (importlib.import_module(cls.__module__), cls.name)
        for cls in service_classes()
        if cls.name in NODES
    ]


@pytest.mark.parametrize("module,service", _shells(), ids=lambda v: getattr(v, "__name__", v))
def test_a_shell_names_only_ports_of_its_own_row(module: ModuleType, service: str) -> None:
    source = inspect.getsource(module)
    assert undeclared(source, service) == []
    if module.__name__ not in STRING_API:
        assert ports_used(source), f"{module.__name__} names no typed port"
        assert string_ports(source) == []


def test_the_checks_can_fail() -> None:
    """Controls: a port of another row with other types, and a port named by string."""
    source = (
        "from common.wiring import ExecutivePorts as P, MapServerPorts\n"
        "async def f(svc):\n"
        "    await svc.call(P.pose, None)\n"
        "    await svc.call(MapServerPorts.dem, None)\n"
        "    svc.publish('detections', None)\n"
    )
    assert undeclared(source, "perception") == ["line 3: ExecutivePorts.pose"]  # dem: same port
    assert string_ports(source) == ["line 5: .publish('detections')"]


def test_a_service_refuses_a_port_it_does_not_declare() -> None:
    """At run time too: a typed port must be one of the service's (equal: same types)."""
    svc = object.__new__(next(c for c in service_classes() if c.name == "perception"))
    svc.keys = RoverKeys("t1")
    assert svc._port("call", MapServerPorts.dem) == (PerceptionPorts.dem, "rover/t1/sim/dem")
    with pytest.raises(LookupError):
        svc._port("call", ExecutivePorts.pose)
    with pytest.raises(LookupError):  # same key, other types
        svc._port("call", wiring.call("dem", ClockTick, Detection))
    assert isinstance(svc, Service)


def test_a_few_types_make_a_union_or_any_message() -> None:
    """``serve``/``call``/``pub`` of a tuple of types take their union (checked by mypy);
    a ``sub`` of a few decodes any message, as the bus does (its `decodes` is None)."""
    assert ExecutivePorts.map_update.types == (DetectionUpdate, GroundImaged)
    assert wiring.GroundPorts.ground_received_all.decodes is None
    assert wiring.EvaluatorPorts.odometry.decodes is RoverState
    assert wiring.LinkPorts.downlink_all.decodes is None  # a relay's


GOOD = """
from common.messages import DetectionUpdate, Empty, Image, RoverState
from common.service import Service
from common.wiring import ExecutivePorts as P


async def good(svc: Service, image: Image, update: DetectionUpdate) -> RoverState:
    label = await svc.call(P.classify, image)
    label.confidence
    await svc.call(P.map_update, update)
    return await svc.call(P.pose, Empty())
"""

WRONG = """
from common.messages import Empty, Image, MissionStatus
from common.service import Service
from common.wiring import ExecutivePorts as P


async def wrong(svc: Service, image: Image, status: MissionStatus) -> None:
    await svc.call(P.pose, image)  # wrong: a request of another type
    svc.publish(P.mission_done, status)  # wrong: a message of another type
    reply = await svc.call(P.capture, Empty())
    reply.confidence  # wrong: an Image has no confidence
"""


@pytest.mark.slow
def test_mypy_refuses_a_wrong_message_for_a_port(tmp_path: Path) -> None:
    """The point of the typed ports, checked on two snippets: the good one is clean, each
    wrong line of the other is an error (about 30 s: mypy reads common/ once, cache in
    tmp_path)."""
    api = pytest.importorskip("mypy.api")
    (tmp_path / "good.py").write_text(GOOD)
    (tmp_path / "wrong.py").write_text(WRONG)
    out, err, _ = api.run(
        [
            "--config-file", str(REPO / "pyproject.toml"),
            "--cache-dir", str(tmp_path / "cache"),
            "--follow-imports=silent",
            str(tmp_path / "good.py"),
            str(tmp_path / "wrong.py"),
        ]
    )
    errors = [line for line in out.splitlines() if ": error:" in line]
    assert not [e for e in errors if "good.py" in e], out + err
    lines = {int(e.split(":")[1]) for e in errors if "wrong.py" in e}
    expected = {n for n, line in enumerate(WRONG.splitlines(), 1) if "# wrong" in line}
    assert len(expected) == 3 and lines == expected, out + err
