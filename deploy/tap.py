"""Print every message on a key expression as one JSON line: ``python -m deploy.tap``.

Each line is ``{"key", "schema", "v", "body"}`` with arrays summarised (dtype, shape, min, max,
mean). ``--alive`` lists the services that hold a liveliness token and exits; ``--count N``
stops after N messages; ``--schemas`` prints the message contracts as JSON Schema.

The tap joins the secured bus as the ``observer`` role (credentials from ``--pki``): it sees
every published key but ground truth, and it can command nothing. ``--insecure`` for a bus
started with ``up.py --insecure``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity
from common.codec import DecodeError
from common.keys import RoverKeys, service_from_alive_key
from common.messages import REGISTRY, describe
from common.service import add_security_arguments


async def tap(config: BusConfig, key: str, count: int | None) -> None:
    async with Bus(config) as bus:
        inbox: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()
        loop, session = bus.loop, bus.session
        assert loop is not None and session is not None, "the bus is not open"
        # raw subscription: the tap shows undecodable payloads too
        sub = session.declare_subscriber(
            key,
            lambda s: loop.call_soon_threadsafe(
                inbox.put_nowait, (str(s.key_expr), s.payload.to_bytes())
            ),
        )
        seen = 0
        try:
            while count is None or seen < count:
                k, payload = await inbox.get()
                try:
                    line = {"key": k, **describe(payload)}
                except DecodeError as exc:
                    line = {"key": k, "undecodable": str(exc), "bytes": len(payload)}
                print(json.dumps(line), flush=True)
                seen += 1
        finally:
            sub.undeclare()


async def list_alive(config: BusConfig, rover_id: str) -> list[str]:
    async with Bus(config) as bus:
        keys = await bus.alive(RoverKeys(rover_id).alive_all)
    return [service_from_alive_key(k) for k in keys]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.tap",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "key", nargs="?", help="key expression to tap (default: rover/<rover-id>/**)"
    )
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="router endpoint (default tls/127.0.0.1:7447)",
    )
    add_security_arguments(parser)
    parser.add_argument("--alive", action="store_true", help="list live services and exit")
    parser.add_argument("--rover-id", default="r1", help="rover namespace (default: r1)")
    parser.add_argument("--count", type=int, help="stop after this many messages")
    parser.add_argument("--schemas", action="store_true", help="print message JSON Schemas")
    args = parser.parse_args(argv)
    if args.schemas:
        schemas = {}
        for name, cls in sorted(REGISTRY.items()):
            try:
                schemas[name] = {"version": cls.VERSION, "schema": cls.model_json_schema()}
            except Exception:  # ndarray fields have no JSON Schema
                schemas[name] = {"version": cls.VERSION, "fields": list(cls.model_fields)}
        print(json.dumps(schemas, indent=1))
        return 0
    config = BusConfig(
        connect=args.connect or ["tls/127.0.0.1:7447"],
        connect_timeout_ms=3000,
        security=BusSecurity(
            mode="insecure" if args.insecure else "mtls", pki_dir=args.pki, role="observer"
        ),
    )
    try:
        if args.alive:
            for name in asyncio.run(list_alive(config, args.rover_id)):
                print(name)
            return 0
        asyncio.run(tap(config, args.key or RoverKeys(args.rover_id).all, args.count))
    except KeyboardInterrupt:
        return 0
    except Exception as exc:
        print(f"tap: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
