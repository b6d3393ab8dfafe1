"""In-process Zenoh router: ``python -m deploy.router [--listen tcp/127.0.0.1:7447]``.

zenohd is not on PyPI, so a Python session in router mode is the router (NOTES). Multicast and
gossip scouting are off; the admin space is on, so ``@/<zid>/router`` shows its locators and
sessions. Prints ``router listening on <locators>`` once ready, then runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from common.bus import Router


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.router",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)",
    )
    parser.add_argument("--no-admin", action="store_true", help="disable the admin space")
    args = parser.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with Router(args.listen or ["tcp/127.0.0.1:7447"], admin=not args.no_admin) as router:
        print(f"router listening on {' '.join(router.locators)}", flush=True)
        stop.wait()
    print("router stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
