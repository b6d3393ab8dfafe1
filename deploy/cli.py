"""One command for the tools: ``bl-eto SUBCOMMAND [ARGS...]`` (``bl-eto --help`` lists them).

Each subcommand is an existing module's ``main``, called with the rest of the command line, so
``bl-eto SUB --help`` is that module's own help and ``bl-eto up ...`` is ``python deploy/up.py
...`` (which keeps working: the design card and CI name it). The table below is the only
place the names live; a module is imported only when its subcommand runs, so ``bl-eto
--help`` stays quick and a tool's heavy imports (torch, pybullet) wait for that tool.
"""

from __future__ import annotations

import difflib
import importlib
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

PROG = "bl-eto"


@dataclass(frozen=True)
class Command:
    """A subcommand: the module whose ``main`` runs it and one line saying what it does.
    ``argv`` False: a ``main()`` that takes no arguments (``--help`` prints its docstring)."""

    module: str
    summary: str
    argv: bool = True

    def main(self) -> Callable[..., Any]:
        main: Callable[..., Any] = importlib.import_module(self.module).main
        return main


COMMANDS: dict[str, Command] = {
    # missions
    "up": Command("deploy.up", "run a mission: router and every service (= python deploy/up.py)"),
    "chaos": Command("deploy.chaos", "a mission with processes killed and frozen on purpose"),
    "busy": Command("deploy.busy", "run a command beside CPU-bound processes (suite under load)"),
    "study": Command("deploy.study.__main__", "run, tabulate, plot and decide a study"),
    "power": Command("deploy.study.power", "how many seeds a paired comparison needs"),
    # on the bus
    "tap": Command("deploy.tap", "print every message on a key expression as JSON lines"),
    "replay": Command("deploy.replay", "replay a recording (mission.mcap) on Zenoh"),
    "router": Command("deploy.router", "run a Zenoh router in this process"),
    "fuzz": Command("deploy.fuzz.__main__", "fuzz every port of the services, live"),
    "bench": Command("deploy.bench", "benchmarks: bus, sim, planners, perception, mission..."),
    "pki": Command("deploy.pki", "the deployment's CA and role certificates"),
    # recordings and results
    "export": Command("services.recorder.ros2bag", "a recording as a ROS 2 bag (MCAP, CDR)"),
    "bag-info": Command("services.recorder.baginfo",
                        "topics, types, counts, rates, bandwidth of any recording or bag"),
    "still": Command("services.recorder.preview", "a still of a recording's viewer channels"),
    "figures": Command("services.evaluator.figures", "redraw a run's figures from its files"),
    "layout": Command("services.recorder.layout", "write docs/foxglove-layout.json",
                      argv=False),
    # worlds, planners, perception
    "preview": Command("sim_bridge.preview", "look at a world: world.json, overview, camera"),
    "coarse-plan": Command("services.coarse_planner.cli", "plan the body once on a map file"),
    "fine-plan": Command("services.fine_planner.cli", "plan one camera sweep on a map file"),
    "train": Command("services.perception.training.train", "train the rock classifier"),
    "eval-classifier": Command("services.perception.training.evaluate",
                               "the classifier on worlds it has never seen"),
    "geometry": Command("deploy.geometry", "which camera geometry can reach the paper's score"),
    "headroom": Command("deploy.headroom",
                        "how much more ground any camera could image from a run's stops"),
    "occlusion": Command("deploy.occlusion", "where the rover's body occludes the camera"),
    "docs": Command("deploy.docs", "write the generated parts of docs/", argv=False),
}

HELP_FLAGS = ("-h", "--help")


def usage() -> str:
    """``bl-eto --help``: every subcommand with its one line."""
    width = max(map(len, COMMANDS))
    lines = [
        f"usage: {PROG} SUBCOMMAND [ARGS...]   ({PROG} SUBCOMMAND --help: its own options)",
        "",
        "BL-ETO, bi-level image-guided ergodic exploration of a simulated Mars rover.",
        "",
        "subcommands:",
        *(f"  {name:<{width}}  {cmd.summary}" for name, cmd in COMMANDS.items()),
    ]
    return "\n".join(lines)


def run(command: Command, args: list[str]) -> int:
    """Run ``command`` with ``args``; its exit code (a main that returns None: 0)."""
    if not command.argv:
        if args and args[0] in HELP_FLAGS:
            doc = importlib.import_module(command.module).__doc__ or command.summary
            print(doc.strip())
            return 0
        if args:
            print(f"{PROG}: this subcommand takes no arguments: {' '.join(args)}",
                  file=sys.stderr)
            return 2
        return int(command.main()() or 0)
    try:
        return int(command.main()(args) or 0)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        code = exc.code
        if code is None or isinstance(code, int):
            return code or 0
        print(code, file=sys.stderr)
        return 1


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if not args:
        print(usage(), file=sys.stderr)
        return 2
    if args[0] in HELP_FLAGS:
        print(usage())
        return 0
    name, rest = args[0], args[1:]
    command = COMMANDS.get(name)
    if command is None:
        close = difflib.get_close_matches(name, COMMANDS, n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        print(f"{PROG}: unknown subcommand {name!r}{hint}; `{PROG} --help` lists them",
              file=sys.stderr)
        return 2
    return run(command, rest)


if __name__ == "__main__":
    sys.exit(main())
