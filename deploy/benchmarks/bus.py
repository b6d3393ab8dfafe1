"""Bus benchmark: the façade against raw zenoh-python, on the insecure and the secured bus.

``python -m deploy.bench bus`` (``--secure`` is accepted and is the default: both buses are
always measured, in the same run, so every figure has its floor beside it).

For each bus (``insecure``: plain tcp; ``secure``: mutual TLS and the full generated access
rules plus two benchmark roles) a router runs in this process and a peer process serves:

- request/reply, 1 KB: the façade (`Bus.request` -> `Bus.serve`, msgpack encode/decode and the
  intake checks) against a raw zenoh ``get`` answered from the queryable's callback, one of
  each in turn;
- pub/sub, 1 KB and 100 KB: messages received by a `Bus.subscribe` (decoded) against a raw
  subscriber callback, while the peer floods with the façade's / a raw BLOCK publisher;
- the intake's refusals: the reply time of a ``too_large`` payload and of a strict-schema
  rejection, against the façade's p50 of a good request.

Reported in the common shape of `report`: the secured and insecure façade's figures, the raw
zenoh figures on the same router, and the ratios (façade / raw; secured / insecure) with their
goals (issue 18: p50 <= 1.3x raw get, pub/sub >= 0.6x raw; issue 12: secured p50 <= 1.3x
insecure, 1 KB throughput >= 0.7x insecure; a refusal's round trip <= 1.1x a good one's).
``--quick`` measures a quarter of the requests and a fifth of the floods.
"""

from __future__ import annotations

import asyncio
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from pydantic import StrictInt

from common.bus import Bus, reply_handler
from common.bus_config import BusConfig, BusSecurity, RouterSecurity
from common.codec import pack
from common.messages import Ack, Message
from common.requests import RemoteError
from common.router import Router
from common.security import ensure_pki
from common.wiring import Role, roles
from deploy.benchmarks.report import ratio, report

PEER_ROLE, CLIENT_ROLE = "bench_peer", "bench_client"
MESSAGES = (
    "put", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
    "declare_liveliness_subscriber", "liveliness_query",
)
GRANTS = {
    r: [(f, m, "bench/**") for m in MESSAGES for f in ("ingress", "egress")]
    for r in (PEER_ROLE, CLIENT_ROLE)
}
REQUESTS = 1000
FLOODS = ((1024, 100_000, "1kb"), (100 * 1024, 10_000, "100kb"))


class Blob(Message):
    """Benchmark payload: a sequence number and opaque bytes."""

    MAX_BYTES = 256 * 1024

    seq: StrictInt  # strict, as the contracts' fields are: a str seq is a schema rejection
    data: bytes


#: A well-formed Blob envelope of 1 KB whose ``seq`` is a string: the echo server's schema
#: refuses it, and `_measure` times that refusal.
NOT_A_BLOB = pack(
    {"schema": Blob.SCHEMA, "v": Blob.VERSION, "body": {"seq": "1", "data": b"y" * 1024}}
)


class FloodRequest(Message):
    count: int
    size: int
    raw: bool = False


def _config(endpoint: str, pki: str | None, role: str) -> BusConfig:
    mode = "mtls" if pki else "insecure"
    return BusConfig(
        connect=[endpoint],
        connect_timeout_ms=20_000,
        security=BusSecurity(mode=mode, pki_dir=pki or "runs/pki", role=role),
    )


# ------------------------------------------------------------------------------------------
# the peer process


async def _peer(endpoint: str, pki: str | None) -> None:
    async with Bus(_config(endpoint, pki, PEER_ROLE)) as bus:
        stop = asyncio.Event()
        session = bus.session
        assert session is not None, "the bus is not open"

        async def echo(req: Blob) -> Blob:
            return req

        def raw_echo(query: Any) -> None:  # the bare library: reply from the callback
            query.reply(query.key_expr, query.payload)

        raw_pub = session.declare_publisher(
            "bench/raw/flood", congestion_control=zenoh.CongestionControl.BLOCK
        )

        async def flood(req: FloodRequest) -> Ack:
            data = b"x" * req.size
            if req.raw:
                payload = pack({"seq": 0, "data": data})

                def put_all() -> None:
                    for _ in range(req.count):
                        raw_pub.put(payload)

                await asyncio.to_thread(put_all)
            else:
                for i in range(req.count):
                    bus.publish("bench/flood", Blob(seq=i, data=data))
                    if i % 2000 == 0:
                        await asyncio.sleep(0)
            return Ack(detail=str(req.count))

        async def quit_(_: Ack) -> Ack:
            stop.set()
            return Ack()

        bus.serve("bench/echo", echo, Blob, max_bytes=64 * 1024)
        queryable = session.declare_queryable("bench/raw/echo", raw_echo)
        bus.serve("bench/flood_start", flood, FloodRequest)
        bus.serve("bench/quit", quit_, Ack)
        bus.declare_token("bench/alive/peer")
        await stop.wait()
        queryable.undeclare()


# ------------------------------------------------------------------------------------------
# measurements in this process


def _percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, round(q * (len(values) - 1)))]


def _raw_latency(session: zenoh.Session, payload: bytes, n: int) -> list[float]:
    lat = []
    for _ in range(n):
        t0 = time.perf_counter()
        replies = list(session.get("bench/raw/echo", payload=payload, timeout=5.0))
        lat.append((time.perf_counter() - t0) * 1e3)
        assert replies and replies[0].ok is not None
    return lat


def _raw_flood(session: zenoh.Session, bus_flood: Any, count: int) -> float:
    """Messages per second into a raw callback while the peer floods raw."""
    seen = [0, 0.0, 0.0]
    done = threading.Event()

    def on_sample(_sample: Any) -> None:
        if seen[0] == 0:
            seen[1] = time.perf_counter()
        seen[0] += 1
        if seen[0] >= count:
            seen[2] = time.perf_counter()
            done.set()

    sub = session.declare_subscriber("bench/raw/flood", on_sample)
    time.sleep(0.3)
    bus_flood()
    done.wait(60.0)
    sub.undeclare()
    return (seen[0] - 1) / (seen[2] - seen[1]) if seen[2] > seen[1] else float("nan")


async def _facade_flood(bus: Bus, size: int, count: int) -> float:
    sub = bus.subscribe("bench/flood", Blob)
    await asyncio.sleep(0.3)
    received, first, last = 0, 0.0, 0.0
    flood = asyncio.ensure_future(
        bus.request("bench/flood_start", FloodRequest(count=count, size=size), Ack, timeout=120)
    )
    watchdog = asyncio.get_running_loop().call_later(60.0, sub.close)
    async for _key, _msg in sub:
        if received == 0:
            first = time.perf_counter()
        received += 1
        if received >= count:
            last = time.perf_counter()
            break
    watchdog.cancel()
    await flood
    sub.close()
    return (received - 1) / (last - first) if last > first else float("nan")


async def _refusal_ms(bus: Bus, payload: bytes, n: int = 200) -> float:
    """p50 [ms] of a request the server refuses (the reply is an error)."""
    loop, session = bus.loop, bus.session
    assert loop is not None and session is not None, "the bus is not open"
    lat = []
    for _ in range(n):
        t0 = time.perf_counter()
        fut = asyncio.get_running_loop().create_future()

        def on_reply(_r: Any, f: asyncio.Future = fut) -> None:
            def resolve() -> None:
                if not f.done():
                    f.set_result(None)

            loop.call_soon_threadsafe(resolve)

        session.get("bench/echo", reply_handler(on_reply, lambda: None),
                    payload=payload, timeout=5.0)
        await asyncio.wait_for(fut, 10.0)
        lat.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(lat)


async def _measure(endpoint: str, pki: str | None, quick: bool = False) -> dict[str, Any]:
    requests = REQUESTS // 4 if quick else REQUESTS
    floods = [(size, count // 5 if quick else count, name) for size, count, name in FLOODS]
    async with Bus(_config(endpoint, pki, CLIENT_ROLE)) as bus:
        loop, session = bus.loop, bus.session
        assert loop is not None and session is not None, "the bus is not open"
        if await bus.wait_alive(["bench/alive/peer"], timeout=30):
            raise RuntimeError("benchmark peer did not come up")
        blob = Blob(seq=0, data=b"y" * 1024)
        for _ in range(100):
            await bus.request("bench/echo", blob, Blob)
            list(session.get("bench/raw/echo", payload=b"y" * 1024, timeout=5.0))
        # interleaved, one of each in turn: a busy machine slows both alike (in two blocks,
        # one could get a quieter slice than the other)
        facade, raw = [], []
        for i in range(requests):
            t0 = time.perf_counter()
            await bus.request("bench/echo", Blob(seq=i, data=blob.data), Blob)
            facade.append((time.perf_counter() - t0) * 1e3)
            raw += _raw_latency(session, b"y" * 1040, 1)  # blocks the loop: nothing else runs
        out: dict[str, Any] = {
            "facade": {
                "request_reply_ms_p50": statistics.median(facade),
                "request_reply_ms_p99": _percentile(facade, 0.99),
            },
            "raw": {
                "get_ms_p50": statistics.median(raw),
                "get_ms_p99": _percentile(raw, 0.99),
            },
        }
        for size, count, name in floods:
            out["facade"][f"pubsub_{name}_msgs_per_s"] = await _facade_flood(bus, size, count)

            def start_raw_flood(size: int = size, count: int = count) -> None:
                asyncio.run_coroutine_threadsafe(
                    bus.request(
                        "bench/flood_start",
                        FloodRequest(count=count, size=size, raw=True),
                        Ack,
                        timeout=120,
                    ),
                    loop,
                )

            out["raw"][f"pubsub_{name}_msgs_per_s"] = await asyncio.to_thread(
                _raw_flood, session, start_raw_flood, count
            )
        too_large = b"z" * (64 * 1024 + 1)
        out["facade"]["too_large_reply_ms_p50"] = await _refusal_ms(bus, too_large)
        out["facade"]["schema_rejection_ms_p50"] = await _refusal_ms(bus, NOT_A_BLOB)
        try:  # the rejection is the contract's, not a crash
            # model_construct skips validation: a str seq, which the server's schema refuses
            bad: dict[str, Any] = {"seq": "1", "data": b""}
            await bus.request("bench/echo", Blob.model_construct(**bad), Blob)
        except RemoteError as exc:
            out["facade"]["schema_rejection_code"] = exc.code
        await bus.request("bench/quit", Ack(), Ack)
    return out


def _one_bus(secure: bool, pki: Path, quick: bool = False) -> dict[str, Any]:
    extra = {r: Role(r, (), token=False) for r in (PEER_ROLE, CLIENT_ROLE)}
    security = RouterSecurity(pki_dir=str(pki), rover_ids=["r1"]) if secure else None
    listen = ["tls/127.0.0.1:0"] if secure else ["tcp/127.0.0.1:0"]
    with Router(listen, security=security, extra_roles=extra, extra_grants=GRANTS) as router:
        endpoint = next(loc for loc in router.locators if "127.0.0.1" in loc)
        pki_arg = str(pki) if secure else ""
        peer = subprocess.Popen(
            [sys.executable, "-m", "deploy.benchmarks.bus", "--peer", endpoint, pki_arg]
        )
        try:
            result = asyncio.run(_measure(endpoint, pki_arg or None, quick))
        finally:
            try:
                peer.wait(timeout=10)
            except subprocess.TimeoutExpired:
                peer.kill()
    return result


def run(argv: list[str] | None = None) -> dict[str, Any]:
    """Both buses, in the common shape of `report` (the old nested figures under details)."""
    flags = set(argv or [])
    unknown = flags - {"--secure", "--quick"}  # --secure: both are always measured
    if unknown:
        raise SystemExit(f"bench bus: unknown options {sorted(unknown)} (--secure, --quick)")
    quick = "--quick" in flags
    with tempfile.TemporaryDirectory() as tmp:
        pki = Path(tmp) / "pki"
        ensure_pki(pki, [*roles(), PEER_ROLE, CLIENT_ROLE])
        result: dict[str, Any] = {}
        for name, secure in (("insecure", False), ("secure", True)):
            print(f"bench bus: {name} bus ...", file=sys.stderr, flush=True)
            result[name] = _one_bus(secure, pki, quick)
    ins, sec = result["insecure"], result["secure"]
    fs, rs, fi = sec["facade"], sec["raw"], ins["facade"]
    figures = {f"secure_{k}": v for k, v in fs.items()} | {
        f"insecure_{k}": v for k, v in fi.items()
    }
    raw = {f"secure_{k}": v for k, v in rs.items()} | {
        f"insecure_{k}": v for k, v in ins["raw"].items()
    }
    ratios = {
        # the deployed (secured) façade against raw zenoh on the same secured router
        "request_reply_p50_over_raw_get": ratio(
            fs["request_reply_ms_p50"], rs["get_ms_p50"], "<= 1.3"
        ),
        "pubsub_1kb_over_raw": ratio(
            fs["pubsub_1kb_msgs_per_s"], rs["pubsub_1kb_msgs_per_s"], ">= 0.6"
        ),
        "pubsub_100kb_over_raw": ratio(
            fs["pubsub_100kb_msgs_per_s"], rs["pubsub_100kb_msgs_per_s"], ">= 0.6"
        ),
        "insecure_request_reply_p50_over_raw_get": ratio(
            fi["request_reply_ms_p50"], ins["raw"]["get_ms_p50"], "<= 1.3"
        ),
        # issue 12: what the security costs
        "secure_p50_over_insecure": ratio(
            fs["request_reply_ms_p50"], fi["request_reply_ms_p50"], "<= 1.3"
        ),
        "secure_pubsub_1kb_over_insecure": ratio(
            fs["pubsub_1kb_msgs_per_s"], fi["pubsub_1kb_msgs_per_s"], ">= 0.7"
        ),
        # a refusal is a whole round trip: ~1.0 means the intake check itself is free
        "too_large_reply_over_p50": ratio(
            fs["too_large_reply_ms_p50"], fs["request_reply_ms_p50"], "<= 1.1"
        ),
        "schema_rejection_over_p50": ratio(
            fs["schema_rejection_ms_p50"], fs["request_reply_ms_p50"], "<= 1.1"
        ),
    }
    details = {"requests": REQUESTS // 4 if quick else REQUESTS, "buses": result}
    return report("bus", figures, raw, ratios, details)


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "--peer":
        asyncio.run(_peer(sys.argv[2], sys.argv[3] if len(sys.argv) > 3 and sys.argv[3] else None))
    else:
        print(json.dumps(run(sys.argv[1:]), indent=1, default=float))
