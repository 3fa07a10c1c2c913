"""Which part of a soak tick takes over 1 ms of CPU time: the controller's parts, the loop, GC.

Runs the segments of ``hidyn soak`` (the same seeds, faults and pushes:
:func:`hidyn.tools.soak.run_segment`) with the controller's ``step`` and the loop's ``step``
wrapped: per tick the thread CPU time of the controller (what ``hidyn soak`` counts as
``cpu_deadline_misses``) and of the whole tick, the controller's own split
(``ControlOutput.timings``: model update, task rows, cascade; wall time), the QP solves, the
mode, the contact set, and every garbage collection (``gc.callbacks``) with the tick it ran in.
Prints, for every tick over ``--threshold`` of controller CPU time, that split, and a summary
of where those ticks' time went; and the collections that ran inside the loop.

    PYTHONPATH=$PWD python benchmarks/sim_soak_ticks.py --sim-time 120 --segment 60 --workers 2
"""

from __future__ import annotations

import argparse
import gc
import resource
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _segment(args: tuple) -> dict:
    index, seed, duration, threshold = args
    from hidyn.experiments.loop import ClosedLoop
    from hidyn.tools import soak

    reset = ClosedLoop.reset
    # every per-tick figure goes into arrays allocated before the run: the instrument itself
    # creates no object the garbage collector tracks (a list of tuples would trigger it)
    capacity = round(duration * 1000) + 10
    columns = ("controller_cpu", "model", "tasks", "solve", "total", "qps", "tick_cpu",
               "gc_us", "gc_generation", "changed", "mode", "switches")
    rec = {name: np.full(capacity, np.nan) for name in columns}
    rec["gc_generation"][:] = -1
    rec["gc_us"][:] = 0.0
    modes: list[str] = []
    state = {"tick": -1, "in_loop": False, "gc0": 0, "gcs": 0}
    active = np.zeros(8, dtype=bool)

    def on_gc(phase: str, info: dict) -> None:
        if phase == "start":
            state["gc0"] = time.thread_time_ns()
        elif state["in_loop"]:
            k = state["tick"]
            rec["gc_us"][k] += (time.thread_time_ns() - state["gc0"]) / 1e3
            rec["gc_generation"][k] = max(rec["gc_generation"][k], info["generation"])
            state["gcs"] += 1

    def patched(loop) -> None:  # ClosedLoop.reset: every scenario's loop is reset once
        reset(loop)
        if "instrumented" in state:
            return
        state["instrumented"] = True
        controller_step = loop.controller.step
        loop_step = loop.step
        contacts = [c.name for c in loop.robot.contacts]

        def timed_controller(q, v, t=0.0):
            u0 = resource.getrusage(resource.RUSAGE_THREAD)
            c0 = time.thread_time_ns()
            out = controller_step(q, v, t)
            cpu = time.thread_time_ns() - c0
            u1 = resource.getrusage(resource.RUSAGE_THREAD)
            k = state["tick"]
            if k >= capacity:
                return out
            rec["controller_cpu"][k] = cpu / 1e3
            # context switches during the step: the thread lost its core (preemption)
            rec["switches"][k] = (u1.ru_nivcsw - u0.ru_nivcsw) + (u1.ru_nvcsw - u0.ru_nvcsw)
            timings = out.timings or {}
            for name in ("model", "tasks", "solve", "total"):
                rec[name][k] = 1e6 * timings.get(name, np.nan)
            rec["qps"][k] = out.solution.qp_solves if out.solution is not None else 0
            if out.mode not in modes:
                modes.append(out.mode)
            rec["mode"][k] = modes.index(out.mode)
            changed = False
            for j, c in enumerate(contacts):
                on = c in loop.controller.active_contacts
                changed |= bool(active[j] != on)
                active[j] = on
            rec["changed"][k] = changed and k > 0
            return out

        def timed_loop_step():
            state["tick"] += 1
            state["in_loop"] = True
            c0 = time.thread_time_ns()
            try:
                return loop_step()
            finally:
                state["in_loop"] = False
                if state["tick"] < capacity:
                    rec["tick_cpu"][state["tick"]] = (time.thread_time_ns() - c0) / 1e3

        loop.controller.step = timed_controller
        loop.step = timed_loop_step

    ClosedLoop.reset = patched
    gc.callbacks.append(on_gc)
    try:
        result = soak.run_segment(index, seed, duration)
    finally:
        gc.callbacks.remove(on_gc)
        ClosedLoop.reset = reset
    n = min(state["tick"] + 1, capacity)
    data = {name: rec[name][:n] for name in columns}
    slow = np.flatnonzero(data["controller_cpu"] > threshold)
    return {"index": index, "ticks": n, "data": data, "slow": slow, "modes": modes,
            "collections": state["gcs"], "summary": result.summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-time", type=float, default=120.0)
    parser.add_argument("--segment", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threshold", type=float, default=1000.0, help="[us] of CPU time")
    parser.add_argument("--show", type=int, default=40, help="slow ticks listed per segment")
    args = parser.parse_args()
    count = max(1, int(np.ceil(args.sim_time / args.segment - 1e-9)))
    tasks = [(k, args.seed, max(min(args.segment, args.sim_time - k * args.segment), 1.0),
              args.threshold) for k in range(count)]
    if args.workers > 1:
        import multiprocessing as mp

        with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(_segment, tasks))
    else:
        results = [_segment(t) for t in tasks]
    ticks = sum(r["ticks"] for r in results)
    cpu = np.concatenate([r["data"]["controller_cpu"] for r in results])
    whole = np.concatenate([r["data"]["tick_cpu"] for r in results])
    from hidyn.tools.machine import format_machine_header

    print(format_machine_header())
    for r in results:
        print(r["summary"])
    print(f"{ticks} ticks; controller CPU [us] median {np.nanmedian(cpu):.0f} p99 "
          f"{np.nanpercentile(cpu, 99):.0f} max {np.nanmax(cpu):.0f}; whole tick CPU median "
          f"{np.nanmedian(whole):.0f} p99 {np.nanpercentile(whole, 99):.0f} max {np.nanmax(whole):.0f}")
    print(f"controller ticks over {args.threshold:.0f} us of CPU: "
          f"{sum(len(r['slow']) for r in results)}  (wall-time columns: the controller's own "
          f"timings; cpu: thread CPU)")
    slow_all = [(r, k) for r in results for k in r["slow"]]
    switched = sum(1 for r, k in slow_all if r["data"]["switches"][k] > 0)
    with_qp = sum(1 for r, k in slow_all if r["data"]["qps"][k] > 0)
    changed = sum(1 for r, k in slow_all if r["data"]["changed"][k])
    with_gc = sum(1 for r, k in slow_all if r["data"]["gc_generation"][k] >= 0)
    burst = sum(1 for r, k in slow_all
                if np.count_nonzero(np.abs(r["slow"] - k) <= 5) > 1)  # another slow tick near
    print(f"of those: {switched} with a context switch inside the controller step, {with_qp} "
          f"with a QP solve, {changed} on a contact change, {with_gc} with a garbage "
          f"collection, {burst} within 5 ticks of another slow tick")
    print(f"{'seg':>3s} {'tick':>6s} {'cpu':>7s} {'model':>7s} {'tasks':>7s} {'solve':>7s} "
          f"{'total':>7s} {'qps':>4s} {'mode':>9s} {'contacts':>9s} {'tick cpu':>8s} {'csw':>4s} "
          f"{'gc us':>6s}")
    for r in results:
        d = r["data"]
        for k in r["slow"][: args.show]:
            mode = r["modes"][int(d["mode"][k])] if np.isfinite(d["mode"][k]) else "?"
            gc_text = (f"{d['gc_us'][k]:6.0f} (gen {int(d['gc_generation'][k])})"
                       if d["gc_generation"][k] >= 0 else "")
            print(f"{r['index']:3d} {k:6d} {d['controller_cpu'][k]:7.0f} {d['model'][k]:7.0f} "
                  f"{d['tasks'][k]:7.0f} {d['solve'][k]:7.0f} {d['total'][k]:7.0f} "
                  f"{int(d['qps'][k]):4d} {mode:>9s} {'changed' if d['changed'][k] else '':>9s} "
                  f"{d['tick_cpu'][k]:8.0f} {int(d['switches'][k]):4d} {gc_text}")
    n_gc = sum(r["collections"] for r in results)
    gc_us = np.concatenate([r["data"]["gc_us"] for r in results])
    print(f"garbage collections inside the loop: {n_gc} (longest tick total {gc_us.max():.0f} us)")


if __name__ == "__main__":
    main()
