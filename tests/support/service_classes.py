"""Every `Service` subclass of the project (sim_bridge and each package under services/), for
the tests that check something of all of them (wiring, config defaults)."""

from __future__ import annotations

import importlib
import pkgutil

import services
from common.service import Service


def service_classes() -> list[type[Service]]:
    """The `Service` classes defined in ``sim_bridge.service`` and ``services.<x>.service``."""
    modules = ["sim_bridge.service"]
    modules += [f"services.{m.name}.service" for m in pkgutil.iter_modules(services.__path__)]
    found: list[type[Service]] = []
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
