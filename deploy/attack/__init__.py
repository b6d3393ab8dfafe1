"""Attacks on a live mission, each as a compromised process: ``python -m deploy.attack``.

An attack holds one or more roles' real credentials from the mission's PKI (a stolen key) and
does what that key allows against a mission started by ``deploy/up.py``; it passes when the
mission's report is what a clean run of the same seed reports (`target.compare`).

Adding attacks: write a module in this package that defines

    ATTACKS: dict[str, Callable[[Target], Awaitable[Outcome]]]

(name -> attack). `collect` imports every module of the package and merges their
``ATTACKS`` (a name defined twice is an error), so ``python -m deploy.attack --list`` and
the tests find a new module without another edit. An attack gets a `target.Target`: the live
mission's endpoint, PKI, rover id, seed and output directory, ``target.session(role)`` to
join the bus with a role's credentials, ``await target.report()`` for the attacked mission's
report once it has ended and ``await target.clean()`` for the clean run's. It returns an
`target.Outcome`, usually `target.compare(...)` of the two reports and what it forged.

Modules: `target` (what an attack gets and how it is judged), `mission` (runs the clean and
the attacked missions), `forgery` (forged detections and summaries, issue 28 item 1).
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Awaitable, Callable

from deploy.attack.target import Outcome, Target

Attack = Callable[[Target], Awaitable[Outcome]]

#: Modules of this package that hold the harness, not attacks.
HARNESS = ("target", "mission")


def collect() -> dict[str, Attack]:
    """Every attack of every module of this package (its ``ATTACKS``), by name."""
    found: dict[str, Attack] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_") or info.name in HARNESS:
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        for name, attack in getattr(module, "ATTACKS", {}).items():
            if name in found:
                raise ValueError(f"attack {name!r} is defined twice ({info.name})")
            found[name] = attack
    return found


__all__ = ["Attack", "Outcome", "Target", "collect"]
