"""Intake benchmark: what a refusal costs, next to a normal small request in the same run.

A secured router runs in this process and the map server in its own; this process calls
``map/update`` as the executive, interleaving (so all kinds share the machine's state):

- ``normal``: a small valid prior the map server already applied (decoded, validated, looked
  up by its prior id, answered ok; no journal write), a fresh request id each time;
- ``decode``: the same prior with a NaN scale (refused by the strict schema at decode);
- ``too_large``: one byte over the key's limit, and ``too_large_far``: 16 times the limit,
  both refused on the zenoh thread before the payload is copied or decoded.

Reported: the reply time [ms] of each (p50, p99, over the same raw query path), each
refusal's p50 as a share of the normal request's p50, and the cost of the checks themselves
inside the server process (size comparison, request metadata, and ``decode`` raising) measured
in this process with the same payloads, as a share of the normal p50; the target is <= 10 %.
For scale, the same measure of the normal request's own decoding is reported beside them: a
strict refusal costs what reading a valid message of that size costs.
"""

from __future__ import annotations

import asyncio
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity, RouterSecurity
from common.codec import DecodeError, pack
from common.keys import RoverKeys
from common.messages import ErrorReply, MapUpdateReply, PriorUpdate, Region, decode, encode
from common.requests import RequestMeta
from common.router import Router
from common.security import ensure_pki
from common.wiring import NODES

REPO = Path(__file__).resolve().parents[2]
RID = "bench"
ROUNDS = 400


def _limit() -> int:
    return next(p.limit for p in NODES["map_server"] if p.kind == "serve"
                and p.key == "map_update")


def _percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, round(q * (len(values) - 1)))]


def _payloads() -> dict[str, bytes]:
    prior = PriorUpdate(prior_id="bench-prior", scale=2.0,
                        regions=[Region(name="a", x_min=10.0, x_max=30.0, y_min=10.0,
                                        y_max=30.0)])
    body = prior.model_dump(mode="python")
    body["scale"] = math.nan
    limit = _limit()
    return {
        "normal": encode(prior),
        "decode": pack({"schema": "PriorUpdate", "v": PriorUpdate.VERSION, "body": body}),
        "too_large": b"\x00" * (limit + 1),
        "too_large_far": b"\x00" * (16 * limit),
    }


def _check_cost_us(payloads: dict[str, bytes], limit: int) -> dict[str, float]:
    """Time of the intake's checks on each payload [us], as the server runs them."""
    types = (PriorUpdate,)
    attachment = RequestMeta("0123456789abcdef", time.time() + 60.0).pack()

    def too_large(p: bytes) -> None:
        assert len(p) > limit

    def strict(p: bytes) -> None:
        RequestMeta.unpack(attachment)
        try:
            msg = decode(p)
            assert isinstance(msg, types)
        except DecodeError:
            return
        raise AssertionError("the strict schema accepted a NaN")

    def accepted(p: bytes) -> None:
        RequestMeta.unpack(attachment)
        assert isinstance(decode(p), types)

    out = {}
    for name, fn, payload in (("too_large", too_large, payloads["too_large"]),
                              ("too_large_far", too_large, payloads["too_large_far"]),
                              ("decode", strict, payloads["decode"]),
                              ("normal (decoded and accepted)", accepted, payloads["normal"])):
        n = 2000
        t0 = time.perf_counter()
        for _ in range(n):
            fn(payload)
        out[name] = (time.perf_counter() - t0) / n * 1e6
    return out


async def _measure(endpoint: str, pki: Path) -> dict[str, Any]:
    keys = RoverKeys(RID)
    config = BusConfig(connect=[endpoint], connect_timeout_ms=20_000,
                       security=BusSecurity(pki_dir=str(pki), role="executive", rover=RID))
    payloads = _payloads()
    async with Bus(config) as bus:
        missing = await bus.wait_alive([keys.alive("map_server")], timeout=60)
        if missing:
            raise RuntimeError("the map server did not come up")
        first = decode(payloads["normal"], PriorUpdate)
        await bus.request(keys.map_update, first, MapUpdateReply)  # applied once, here
        session = bus.session
        assert session is not None, "the bus is not open"

        def query(payload: bytes) -> tuple[float, str]:
            meta = RequestMeta(f"b{time.perf_counter_ns()}", time.time() + 10.0)
            t0 = time.perf_counter()
            replies = list(session.get(keys.map_update, payload=payload,
                                       attachment=meta.pack(), timeout=10.0))
            ms = (time.perf_counter() - t0) * 1e3
            if not replies:
                return ms, "none"
            if replies[0].ok is not None:
                return ms, "ok"
            err = replies[0].err
            assert err is not None, "a reply is ok or an error"
            return ms, decode(err.payload.to_bytes(), ErrorReply).code

        lat: dict[str, list[float]] = {k: [] for k in payloads}
        codes: dict[str, set[str]] = {k: set() for k in payloads}
        for i in range(ROUNDS + 20):
            for name, payload in payloads.items():
                ms, code = await asyncio.to_thread(query, payload)
                if i >= 20:  # warm-up
                    lat[name].append(ms)
                    codes[name].add(code)
        via_bus = []
        for _ in range(ROUNDS):
            t0 = time.perf_counter()
            await bus.request(keys.map_update, first, MapUpdateReply)
            via_bus.append((time.perf_counter() - t0) * 1e3)
    normal_p50 = statistics.median(lat["normal"])
    checks = _check_cost_us(payloads, _limit())
    result: dict[str, Any] = {
        "rounds": ROUNDS,
        "limit_bytes": _limit(),
        "normal_request_bytes": len(payloads["normal"]),
        "codes": {k: sorted(v) for k, v in codes.items()},
        "reply_ms": {
            k: {"p50": round(statistics.median(v), 3), "p99": round(_percentile(v, 0.99), 3)}
            for k, v in lat.items()
        },
        "normal_via_bus_request_ms_p50": round(statistics.median(via_bus), 3),
        "reply_p50_share_of_normal": {
            k: round(statistics.median(v) / normal_p50, 3) for k, v in lat.items()
            if k != "normal"
        },
        "check_cost_us": {k: round(v, 2) for k, v in checks.items()},
        "check_cost_share_of_normal_p50": {
            k: round(v / 1e3 / normal_p50, 4) for k, v in checks.items()
        },
    }
    result["checks_within_10_percent"] = all(
        v <= 0.10 for k, v in result["check_cost_share_of_normal_p50"].items()
        if not k.startswith("normal")
    )
    return result


def run() -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bl_eto_intake_") as tmp:
        pki = Path(tmp) / "pki"
        ensure_pki(pki, rovers=[RID])
        with Router(["tls/127.0.0.1:0"], security=RouterSecurity(pki_dir=str(pki),
                                                                 rover_ids=[RID])) as router:
            endpoint = next(loc for loc in router.locators if loc.startswith("tls/127.0.0.1:"))
            log = open(Path(tmp) / "map_server.log", "wb")
            server = subprocess.Popen(
                [sys.executable, "-m", "services.map_server", "--connect", endpoint,
                 "--pki", str(pki), "--rover-id", RID, "--set", "dem_wait_s=0",
                 "--set", f'state_dir="{Path(tmp) / "state"}"', "--log-level", "ERROR"],
                cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
            )
            try:
                result = asyncio.run(_measure(endpoint, pki))
            finally:
                server.terminate()
                try:
                    server.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    server.kill()
                log.close()
    result["targets"] = {"check_cost_share_of_normal_p50": "<= 0.10"}
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(run()))
