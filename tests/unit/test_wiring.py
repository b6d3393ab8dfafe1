"""The declared wiring of all services is consistent (dora-style dataflow check).

Every subscribed key has a publisher of the same message type, every called key a server
with the same request and reply types, and no autonomy service touches ground truth.
"""

from __future__ import annotations

import importlib
import pkgutil

import pytest

import services
from common.service import Port, Service

EVALUATOR_ONLY = {"truth", "image_truth"}


def _service_classes() -> list[type[Service]]:
    modules = ["sim_bridge.service"]
    modules += [f"services.{m.name}.service" for m in pkgutil.iter_modules(services.__path__)]
    found = []
    for name in modules:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        found += [
            obj
            for obj in vars(module).values()
            if isinstance(obj, type)
            and issubclass(obj, Service)
            and obj is not Service
            and obj.__module__ == name
        ]
    return found


def _types(port: Port) -> tuple[type, ...]:
    return port.msg if isinstance(port.msg, tuple) else (port.msg,)


SERVICES = _service_classes()


def test_services_found() -> None:
    if not SERVICES:
        pytest.skip("no services yet")
    assert len({s.name for s in SERVICES}) == len(SERVICES), "duplicate service names"


@pytest.mark.parametrize("svc", SERVICES, ids=lambda s: s.name)
def test_subscriptions_have_publishers(svc: type[Service]) -> None:
    pubs = {(p.key, t) for s in SERVICES for p in s.ports if p.kind == "pub" for t in _types(p)}
    for port in svc.ports:
        if port.kind == "sub":
            for t in _types(port):
                assert (port.key, t) in pubs, f"{svc.name} subscribes {port.key} ({t.__name__})"


@pytest.mark.parametrize("svc", SERVICES, ids=lambda s: s.name)
def test_calls_have_servers(svc: type[Service]) -> None:
    serves = {
        (p.key, t, p.reply)
        for s in SERVICES
        for p in s.ports
        if p.kind == "serve"
        for t in _types(p)
    }
    for port in svc.ports:
        if port.kind == "call":
            for t in _types(port):
                assert (port.key, t, port.reply) in serves, (
                    f"{svc.name} calls {port.key} with {t.__name__} -> {port.reply}"
                )


@pytest.mark.parametrize("svc", SERVICES, ids=lambda s: s.name)
def test_only_the_evaluator_reads_ground_truth(svc: type[Service]) -> None:
    if svc.name == "evaluator":
        return
    for port in svc.ports:
        if port.kind in ("sub", "call"):
            assert port.key not in EVALUATOR_ONLY, f"{svc.name} reads {port.key}"
