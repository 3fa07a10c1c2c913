"""Round-trip latency of the transports a controller and a robot driver could use on one host.

``hidyn bench transport [--samples N] [--transports shm,zenoh,dds]``: a child process echoes
a message the size of one sensor sample (the sarcos-lower-body sample block of
:mod:`hidyn.sim.shm`) back to the parent; prints median, p99 and max of the round trip [ms].

- ``shm``: the seqlock blocks of :mod:`hidyn.sim.shm` (both ends poll, yielding the CPU
  between polls);
- ``zenoh``: eclipse-zenoh publisher/subscriber pairs in peer mode (``pip install hidyn[zenoh]``);
- ``dds``: cyclonedds writer/reader pairs (``pip install hidyn[dds]``).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

import numpy as np

from hidyn.tools.machine import format_machine_header

PAYLOAD = 125  # float64 values: the sarcos-lower-body sample (3 + 2 * 14 + 14 + 10 + 12 + 14)


def _stats(x) -> str:
    x = np.asarray(x) / 1e6
    return f"median {np.median(x):.4f}  p99 {np.percentile(x, 99):.4f}  max {x.max():.4f} ms"


# ------------------------------------------------------------------------------------- shm
def _shm_echo(name: str, n: int) -> None:
    from multiprocessing import shared_memory

    from hidyn.sim.shm import _Block

    shm = shared_memory.SharedMemory(name=name)  # the parent's resource tracker owns it
    ping, pong = _Block(shm.buf, 0, PAYLOAD), _Block(shm.buf, 8 * (PAYLOAD + 1), PAYLOAD)
    seen = 0
    for _ in range(n + 50):
        while True:
            v = ping.version()
            if v != seen and not v & 1 and ping.read() == v:
                seen = v
                break
            os.sched_yield()  # a pure spin starves the peer on a loaded machine
        pong.write(ping.copy)
    del ping, pong
    shm.close()


def bench_shm(n: int) -> np.ndarray:
    from multiprocessing import shared_memory

    from hidyn.sim.shm import _Block

    shm = shared_memory.SharedMemory(create=True, size=16 * (PAYLOAD + 1))
    ping, pong = _Block(shm.buf, 0, PAYLOAD), _Block(shm.buf, 8 * (PAYLOAD + 1), PAYLOAD)
    child = mp.get_context("spawn").Process(target=_shm_echo, args=(shm.name, n))
    child.start()
    msg = np.zeros(PAYLOAD)
    out = np.zeros(n + 50, dtype=np.int64)
    seen = 0
    for k in range(n + 50):  # the first 50 (the child starting) are not counted
        msg[0] = k
        t0 = time.perf_counter_ns()
        ping.write(msg)
        while True:
            v = pong.version()
            if v != seen and not v & 1 and pong.read() == v:
                seen = v
                break
            os.sched_yield()
        out[k] = time.perf_counter_ns() - t0
    child.join(timeout=30)
    del ping, pong
    shm.close()
    shm.unlink()
    return out[50:]


# ----------------------------------------------------------------------------------- zenoh
def _zenoh_echo(n: int, ready) -> None:
    import queue

    import zenoh

    session = zenoh.open(zenoh.Config())
    pub = session.declare_publisher("hidyn/bench/pong")
    q: queue.SimpleQueue = queue.SimpleQueue()
    sub = session.declare_subscriber("hidyn/bench/ping", lambda s: q.put(s.payload.to_bytes()))
    ready.set()
    for _ in range(n + 50):
        try:
            pub.put(q.get(timeout=10))
        except queue.Empty:
            break
    sub.undeclare()
    session.close()


def bench_zenoh(n: int) -> np.ndarray:
    import queue

    import zenoh

    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    child = ctx.Process(target=_zenoh_echo, args=(n, ready))
    child.start()
    session = zenoh.open(zenoh.Config())
    pub = session.declare_publisher("hidyn/bench/ping")
    q: queue.SimpleQueue = queue.SimpleQueue()
    sub = session.declare_subscriber("hidyn/bench/pong", lambda s: q.put(time.perf_counter_ns()))
    ready.wait(30)
    msg = np.zeros(PAYLOAD).tobytes()
    for _ in range(50):  # discovery and warm-up
        pub.put(msg)
        try:
            q.get(timeout=2)
        except queue.Empty:
            pass
    out = np.zeros(n, dtype=np.int64)
    for k in range(n):
        t0 = time.perf_counter_ns()
        pub.put(msg)
        out[k] = q.get(timeout=10) - t0
    sub.undeclare()
    session.close()
    child.join(timeout=30)
    return out


# ------------------------------------------------------------------------------------- dds
def _dds_types():
    import types
    from dataclasses import dataclass

    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.types import array, float64

    # annotations as objects (this module's are strings, resolved in another module)
    fields = {"data": array[float64, PAYLOAD]}
    cls = types.new_class("Msg", (IdlStruct,), {"typename": "hidyn.Msg"},
                          lambda ns: ns.update(__annotations__=fields))
    return dataclass(cls)


def _dds_echo(n: int, ready) -> None:
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    msg_type = _dds_types()
    dp = DomainParticipant()
    reader = DataReader(dp, Topic(dp, "hidyn_ping", msg_type))
    writer = DataWriter(dp, Topic(dp, "hidyn_pong", msg_type))
    ws = WaitSet(dp)
    ws.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    ready.set()
    done = 0
    while done < n + 50:
        if not ws.wait(10_000_000_000):
            break
        for s in reader.take(N=100):
            writer.write(s)
            done += 1


def bench_dds(n: int) -> np.ndarray:
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    child = ctx.Process(target=_dds_echo, args=(n, ready))
    child.start()
    msg_type = _dds_types()
    dp = DomainParticipant()
    writer = DataWriter(dp, Topic(dp, "hidyn_ping", msg_type))
    reader = DataReader(dp, Topic(dp, "hidyn_pong", msg_type))
    ws = WaitSet(dp)
    ws.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    ready.wait(30)
    msg = msg_type(data=[0.0] * PAYLOAD)

    def once() -> bool:
        writer.write(msg)
        while not reader.take(N=1):
            if not ws.wait(2_000_000_000):
                return False
        return True

    for _ in range(50):
        once()
    out = np.zeros(n, dtype=np.int64)
    for k in range(n):
        t0 = time.perf_counter_ns()
        once()
        out[k] = time.perf_counter_ns() - t0
    child.join(timeout=30)
    return out


BENCHES = {"shm": bench_shm, "zenoh": bench_zenoh, "dds": bench_dds}


def main(argv: list[str] | None = None) -> int:
    """``hidyn bench transport``; returns the exit code."""
    p = argparse.ArgumentParser(prog="hidyn bench transport", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=5000)
    p.add_argument("--transports", default="shm,zenoh,dds")
    args = p.parse_args(argv)
    print(format_machine_header())
    print(f"round trip of a {PAYLOAD * 8}-byte message, {args.samples} samples, parent <-> child process")
    for name in args.transports.split(","):
        try:
            result = BENCHES[name](args.samples)
        except ImportError as e:
            print(f"{name:<6} not installed ({e.name}): pip install hidyn[{'dds' if name == 'dds' else name}]")
            continue
        print(f"{name:<6} {_stats(result)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
