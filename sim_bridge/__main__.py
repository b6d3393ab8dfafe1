"""``python -m sim_bridge`` runs the simulator bridge service;
``python -m sim_bridge preview --seed S --out DIR`` writes a look at a world."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] == "preview":
        from sim_bridge.preview import main as preview_main

        return preview_main(args[1:])
    from common.service import run_service
    from sim_bridge.service import SimBridge

    return run_service(SimBridge, args)


if __name__ == "__main__":
    sys.exit(main())
