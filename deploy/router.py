"""In-process Zenoh router: ``python -m deploy.router [--listen tls/127.0.0.1:7447]``.

zenohd is on neither PyPI nor Debian here, so a Python session in router mode is the router.
By default it is secured (docs/security.md): it listens on tls/ endpoints with the ``router``
certificate of ``--pki`` (or of ``--identity DIR``, the router's own identity directory),
accepts only clients with a certificate of the same CA, and
enforces the access rules generated from the wiring table for ``--rover-id`` (default deny):
one subject per role and rover, certificate CN ``<role>.<rover>``.
``--insecure`` listens on plain tcp with no rules. Multicast and gossip scouting are off; the
admin space is on, so ``@/<zid>/router`` shows its locators and sessions. ``--audit-log FILE``
writes every refused TLS handshake and every denied operation (subject, key, action) to FILE,
one JSON record a line (`common.audit`; up.py passes ``<out>/logs/audit.log``). Prints ``router
listening on <locators>`` once ready, then runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from common.audit import LOG_DIRECTIVES, StdoutAudit
from common.bus import init_zenoh_log
from common.bus_config import RouterSecurity
from common.router import Router
from common.security import SecurityError
from common.service import add_security_arguments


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
    parser.add_argument(
        "--audit-log",
        type=Path,
        metavar="FILE",
        help="write refused handshakes and denied operations to FILE (JSON lines)",
    )
    parser.add_argument(
        "--rover-id",
        action="append",
        metavar="ID",
        help="rover whose keys the access rules cover (repeatable; default r1)",
    )
    parser.add_argument(
        "--identity",
        metavar="DIR",
        help="the router's own identity directory (ca.pem, cert.pem, key.pem; up.py passes "
        "<pki>/ids/router): then nothing else of --pki is read",
    )
    add_security_arguments(parser)
    args = parser.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    proto = "tcp" if args.insecure else "tls"
    listen = args.listen or [f"{proto}/127.0.0.1:7447"]
    security = None if args.insecure else RouterSecurity(
        pki_dir=args.pki, rover_ids=args.rover_id or ["r1"], identity_dir=args.identity
    )
    audit = None
    if args.audit_log is not None:
        audit = StdoutAudit(args.audit_log)  # before zenoh's log: it keeps the stdout it finds
        init_zenoh_log(LOG_DIRECTIVES)
    try:
        try:
            router = Router(listen, admin=not args.no_admin, security=security)
        except SecurityError as exc:
            print(f"router: {exc}", file=sys.stderr, flush=True)
            return 2
        with router:
            mode = "insecure (no authentication)" if args.insecure else "mutual TLS + access rules"
            audited = f", audit to {args.audit_log}" if audit is not None else ""
            print(f"router listening on {' '.join(router.locators)}, {mode}{audited}", flush=True)
            stop.wait()
        print("router stopped", flush=True)
        return 0
    finally:
        if audit is not None:
            audit.close()


if __name__ == "__main__":
    sys.exit(main())
