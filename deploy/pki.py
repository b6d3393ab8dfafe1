"""The deployment's credentials: ``python -m deploy.pki {init,issue,rotate,show} [--pki DIR]``.

This is the provisioning step, and the only code that reads the CA key (``<pki>/ca/ca.key``).
``init`` creates the CA if there is none and one identity per role and rover (CN
``<role>.<rover>``, each in its own 0700 directory ``<pki>/ids/<role>.<rover>/``), re-issuing
those that are missing, expiring (``--days``, default 7), of another CA or of the wrong kind.
``deploy/up.py`` runs ``init`` as a separate process, and logs it, only when its check (which
reads certificates, never the CA key) finds something to issue; once provisioned, the CA key can
leave the machine and up.py still starts. ``show`` lists what is there, ``issue ROLE`` issues one
role's identity again (e.g. after a key was exposed), ``--router-host`` names more router hosts
for a multi-machine set-up, ``rotate`` replaces everything (a new CA and new identities; copy
the directory to every machine afterwards). docs/security.md explains the layout.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from cryptography import x509

from common.security import (
    CERT_DAYS,
    DEFAULT_ROVER,
    LOCAL_HOSTS,
    ROUTER_ROLE,
    SecurityError,
    ensure_pki,
    issue_role,
)
from common.wiring import roles


def show(pki: Path) -> int:
    if not (pki / "ca.pem").exists():
        print(f"{pki}: no CA yet (python -m deploy.pki init --pki {pki})")
        return 1
    ca = x509.load_pem_x509_certificate((pki / "ca.pem").read_bytes())
    print(f"CA    {ca.subject.rfc4514_string()}  until {ca.not_valid_after_utc:%Y-%m-%d}")
    if (pki / "roles").exists():
        print(f"{pki / 'roles'}: every role's key of the layout before issue 28, in one "
              "directory: remove it once no process of older code uses it")
    for cert_path in sorted((pki / "ids").glob("*/cert.pem")):
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        try:
            cert.verify_directly_issued_by(ca)
            trust = "ok"
        except Exception:
            trust = "NOT SIGNED BY THIS CA"
        try:
            san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            hosts = ",".join(str(n.value) for n in san)
        except x509.ExtensionNotFound:
            hosts = "-"
        try:
            eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
            use = "+".join(sorted(u._name for u in eku))
        except x509.ExtensionNotFound:
            use = "any"
        print(
            f"{cert_path.parent.name:<22} CN={cert.subject.rfc4514_string()[3:]:<22} "
            f"until {cert.not_valid_after_utc:%Y-%m-%d %H:%M}  {use:<10} hosts {hosts}  {trust}"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.pki",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("command", choices=["init", "issue", "rotate", "show"])
    parser.add_argument("role", nargs="?", help="the role for `issue`")
    parser.add_argument("--pki", type=Path, default=Path("runs/pki"), help="default: %(default)s")
    parser.add_argument(
        "--rover-id",
        action="append",
        default=[],
        metavar="ID",
        help=f"a rover to issue identities for (repeatable; default {DEFAULT_ROVER})",
    )
    parser.add_argument(
        "--days",
        type=int,
        default=CERT_DAYS,
        help="validity of the identities' certificates [days] (default: %(default)s)",
    )
    parser.add_argument(
        "--router-host",
        action="append",
        default=[],
        metavar="HOST",
        help="a name or address clients dial the router by (repeatable; 127.0.0.1 and "
        "localhost are always included)",
    )
    args = parser.parse_args(argv)
    hosts = (*LOCAL_HOSTS, *args.router_host)
    rovers = args.rover_id or [DEFAULT_ROVER]
    if args.days < 1:
        parser.error("--days must be at least 1")
    try:
        if args.command == "show":
            return show(args.pki)
        if args.command == "rotate":
            if args.pki.exists():
                shutil.rmtree(args.pki)
            print(f"removed the old credentials in {args.pki}")
        if args.command in ("init", "rotate"):
            issued = ensure_pki(args.pki, roles(), hosts, rovers=rovers, days=args.days)
            print("\n".join(f"issued {x}" for x in issued) or "nothing to do: all valid")
            return 0
        if not args.role:
            parser.error("issue needs a ROLE")
        known = set(roles()) | {ROUTER_ROLE}
        if args.role not in known:
            parser.error(f"unknown role {args.role!r} (one of {', '.join(sorted(known))})")
        for rover in rovers if args.role != ROUTER_ROLE else [DEFAULT_ROVER]:
            issue_role(args.pki, args.role, hosts, days=args.days, rover=rover)
            print(f"issued {args.role} on {rover}")
        return 0
    except SecurityError as exc:
        print(f"pki: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
