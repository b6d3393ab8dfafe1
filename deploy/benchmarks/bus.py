"""Bus benchmark: request/reply latency and pub/sub throughput between two processes.

A router runs in this process; a peer process (``--peer``) serves an echo queryable and, on
request, floods a key with msgpack `Blob` messages. Latency is measured through the asyncio
façade (`Bus.request`); throughput counts only messages received and decoded by a `Bus`
subscription in this process, during a fixed number of sent messages.
"""

from __future__ import annotations

import asyncio
import statistics
import subprocess
import sys
import time

from common.bus import Bus, BusConfig, Router
from common.messages import Ack, Message


class Blob(Message):
    """Benchmark payload: a sequence number and opaque bytes."""

    seq: int
    data: bytes


class FloodRequest(Message):
    count: int
    size: int


async def _peer(endpoint: str) -> None:
    async with Bus(BusConfig(connect=[endpoint])) as bus:
        stop = asyncio.Event()

        async def echo(req: Blob) -> Blob:
            return req

        async def flood(req: FloodRequest) -> Ack:
            data = b"x" * req.size
            for i in range(req.count):
                bus.publish("bench/flood", Blob(seq=i, data=data))
                if i % 2000 == 0:
                    await asyncio.sleep(0)
            return Ack(detail=str(req.count))

        async def quit_(_: Ack) -> Ack:
            stop.set()
            return Ack()

        bus.serve("bench/echo", echo, Blob)
        bus.serve("bench/flood_start", flood, FloodRequest)
        bus.serve("bench/quit", quit_, Ack)
        bus.declare_token("bench/alive/peer")
        await stop.wait()


def _percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, round(q * (len(values) - 1)))]


async def _measure(endpoint: str) -> dict[str, float]:
    async with Bus(BusConfig(connect=[endpoint])) as bus:
        missing = await bus.wait_alive(["bench/alive/peer"], timeout=20)
        if missing:
            raise RuntimeError("benchmark peer did not come up")
        payload = Blob(seq=0, data=b"y" * 1024)
        for _ in range(50):
            await bus.request("bench/echo", payload, Blob)
        lat = []
        for i in range(1000):
            t0 = time.perf_counter()
            await bus.request("bench/echo", Blob(seq=i, data=payload.data), Blob)
            lat.append((time.perf_counter() - t0) * 1e3)
        out = {
            "request_reply_ms_p50": statistics.median(lat),
            "request_reply_ms_p99": _percentile(lat, 0.99),
        }
        for size, count, name in ((1024, 200_000, "1kb"), (100 * 1024, 20_000, "100kb")):
            sub = bus.subscribe("bench/flood", Blob)
            await asyncio.sleep(0.3)  # let the subscription reach the peer through the router
            received = 0
            first = last = 0.0
            flood = asyncio.ensure_future(
                bus.request(
                    "bench/flood_start", FloodRequest(count=count, size=size), Ack, timeout=120
                )
            )
            # a stall (lost messages) ends the count instead of hanging the benchmark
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
            dt = (last - first) if last > first else float("nan")
            out[f"pubsub_{name}_msgs_per_s"] = (received - 1) / dt
            out[f"pubsub_{name}_received"] = received
            out[f"pubsub_{name}_sent"] = count
        await bus.request("bench/quit", Ack(), Ack)
    return out


def run() -> dict[str, float]:
    with Router(["tcp/127.0.0.1:0"]) as router:
        endpoint = router.locators[0]
        peer = subprocess.Popen([sys.executable, "-m", "deploy.benchmarks.bus", "--peer", endpoint])
        try:
            result = asyncio.run(_measure(endpoint))
        finally:
            try:
                peer.wait(timeout=5)
            except subprocess.TimeoutExpired:
                peer.kill()
    result["targets"] = {"request_reply_ms_p50": "<= 1", "pubsub_1kb_msgs_per_s": ">= 100000"}
    return result


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--peer":
        asyncio.run(_peer(sys.argv[2]))
