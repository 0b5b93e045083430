"""Bus throughput and latency against a plain asyncio.Queue producer/consumer, in the same process.

Measures publish -> handler delivery for 1 and 10 subscribers on a reliable topic, and the publish-to-handler
latency (p50/p99) with 10 subscribers at a moderate rate. The baseline moves the same number of deliveries through
one asyncio.Queue per consumer. Last line: JSON with bus_msgs_per_s, queue_msgs_per_s, ratio, p99_latency_us.
"""

from __future__ import annotations

import asyncio
import json
import statistics
import sys
import time
from dataclasses import dataclass

from robot_runtime import Bus, Message, RealClock, Topic, reliable

N = 50_000


@dataclass(frozen=True)
class Ping(Message):
    sent: float


async def bus_throughput(n_subs: int) -> float:
    bus = Bus(RealClock())
    topic = Topic("bench", Ping, reliable(1024))
    done = asyncio.Event()
    counts = [0] * n_subs

    def make(i: int):
        def handler(m: Ping) -> None:
            counts[i] += 1
            if counts[i] == N and all(c == N for c in counts):
                done.set()
        return handler

    runners = [asyncio.ensure_future(bus.subscribe(topic, make(i)).run()) for i in range(n_subs)]
    t0 = time.perf_counter()
    for _ in range(N):
        await bus.publish(topic, Ping(0.0))
    await done.wait()
    dt = time.perf_counter() - t0
    for r in runners:
        r.cancel()
    return N * n_subs / dt


async def queue_throughput(n_subs: int) -> float:
    queues = [asyncio.Queue(1024) for _ in range(n_subs)]
    done = asyncio.Event()
    counts = [0] * n_subs

    async def consumer(i: int) -> None:
        q = queues[i]
        while True:
            q.get_nowait() if not q.empty() else await q.get()
            counts[i] += 1
            if counts[i] == N and all(c == N for c in counts):
                done.set()

    tasks = [asyncio.ensure_future(consumer(i)) for i in range(n_subs)]
    t0 = time.perf_counter()
    for _ in range(N):
        m = Ping(0.0)
        for q in queues:
            await q.put(m)
    await done.wait()
    dt = time.perf_counter() - t0
    for t in tasks:
        t.cancel()
    return N * n_subs / dt


async def latency_us(n_subs: int, n: int = 5000) -> list[float]:
    """Publish one message at a time and wait for all handlers: the added delay of the bus itself."""
    bus = Bus(RealClock())
    topic = Topic("lat", Ping, reliable())
    lat: list[float] = []
    remaining = [0]
    done = asyncio.Event()

    def handler(m: Ping) -> None:
        lat.append((time.perf_counter() - m.sent) * 1e6)
        remaining[0] -= 1
        if remaining[0] == 0:
            done.set()

    runners = [asyncio.ensure_future(bus.subscribe(topic, handler).run()) for _ in range(n_subs)]
    for _ in range(n):
        remaining[0] = n_subs
        done.clear()
        await bus.publish(topic, Ping(time.perf_counter()))
        await done.wait()
    for r in runners:
        r.cancel()
    return lat


def pct(xs: list[float], q: float) -> float:
    return statistics.quantiles(xs, n=100)[int(q) - 1]


async def main() -> dict[str, float]:
    await bus_throughput(1)  # warm-up
    res: dict[str, float] = {}
    for n_subs in (1, 10):
        b = max([await bus_throughput(n_subs) for _ in range(3)])
        q = max([await queue_throughput(n_subs) for _ in range(3)])
        res[f"bus_msgs_per_s_{n_subs}"] = round(b)
        res[f"queue_msgs_per_s_{n_subs}"] = round(q)
        print(f"{n_subs:>2} subscribers: bus {b:,.0f} deliveries/s, asyncio.Queue {q:,.0f}/s, ratio {b / q:.2f}",
              file=sys.stderr)
    lat = await latency_us(10)
    res["bus_msgs_per_s"] = res["bus_msgs_per_s_10"]
    res["queue_msgs_per_s"] = res["queue_msgs_per_s_10"]
    res["ratio"] = round(res["bus_msgs_per_s"] / res["queue_msgs_per_s"], 3)
    res["p50_latency_us"] = round(pct(lat, 50), 1)
    res["p99_latency_us"] = round(pct(lat, 99), 1)
    print(f"latency with 10 subscribers: p50 {res['p50_latency_us']} us, p99 {res['p99_latency_us']} us",
          file=sys.stderr)
    return res


if __name__ == "__main__":
    print(json.dumps(asyncio.run(main())))
