"""Camera methods of Table I (paper Sec. V-B): what the camera does in one coarse step's sweep.

Every module of this package defines one method: a class that follows `CameraMethod`, named
by its ``name`` and exported as the module's ``METHOD``. `METHODS` collects them from the
modules it finds here, so a new method is one new module (the mission config accepts its
name; the message contracts' ``method`` fields and the deploy tools list the names too).
A method sees one sweep through a `SweepContext` (services/executive/sweep_context.py: the
camera's pose, the sweep's name and the camera operations `image_at`, `sweep_map`,
`fine_plan`, `fan_targets`, `fallback`, `over`, which count what every image gave) and its
parameters through a `CameraConfig`; it imports nothing else of the executive.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import TYPE_CHECKING, ClassVar, Protocol

if TYPE_CHECKING:
    from services.executive.sweep_context import CameraConfig, SweepContext


class CameraMethod(Protocol):
    """One camera method: built once per mission from its config, asked for every sweep.

    A method may also name the Phi_c its body plans on, ``body_map`` (a
    `common.messages.PhiCKind`; absent: ``"paper"``): the coverage methods (bl-eto+, nbv, sweep)
    plan the body on Phi_c with the seen ground taken out."""

    name: ClassVar[str]

    def __init__(self, config: CameraConfig) -> None: ...

    async def sweep(self, mission: SweepContext) -> None:
        """Image from the current body pose (the mission has not ended when it is called)."""
        ...


def _discover() -> dict[str, type[CameraMethod]]:
    methods: dict[str, type[CameraMethod]] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{__name__}.{info.name}")
        method = getattr(module, "METHOD", None)
        if method is None:
            raise ImportError(f"{module.__name__} defines no METHOD")
        if method.name in methods:
            raise ImportError(f"camera method {method.name!r} defined twice")
        methods[method.name] = method
    return methods


#: Method name -> its class, for every module of this package.
METHODS: dict[str, type[CameraMethod]] = _discover()
