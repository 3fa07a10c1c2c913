"""How late a 1 kHz loop that does nothing of hidyn's wakes up on this machine.

``python benchmarks/stall_probe.py [--cpu 1] [--rt-priority 50] [--seconds 30] [--busy-ms 0.4]
[--pair]``:
the wait of ``hidyn control`` and ``hidyn sim-server`` (sleep, then spin the last 0.2 ms, 1 us
timer slack) and ``--busy-ms`` of spinning per 1 ms tick, on one CPU, under the same scheduling
options; prints how many wake-ups were late by more than 0.1 and 1 ms, the longest, and the
CPU's steal time (``/proc/stat``: time the hypervisor ran something else) over the run. What
this loop sees, the real loops cannot do better than. The late wake-ups are grouped into
bursts (late wake-ups less than 20 ms apart), with the median time between bursts: a machine
that stalls its processes periodically shows it there. ``--pair`` runs a second loop at the
same time in another process (on the other of two CPUs when ``--cpu`` is given), as ``hidyn
control`` and ``hidyn sim-server`` run side by side, and prints both.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from hidyn.sim.robot_io import realtime_setup, wait_until
from hidyn.tools.machine import format_machine_header


def steal_ms(cpu: int | None) -> int:
    """Steal time of one CPU (or all) so far [ms]; 0 where /proc/stat is not there."""
    name = "cpu" if cpu is None else f"cpu{cpu}"
    try:
        with open("/proc/stat") as f:
            for line in f:
                fields = line.split()
                if fields[0] == name:
                    return int(fields[8]) * 10  # USER_HZ = 100
    except OSError:
        pass
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cpu", type=int)
    p.add_argument("--rt-priority", type=int)
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--busy-ms", type=float, default=0.4)
    p.add_argument("--quiet-header", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--pair", action="store_true",
                   help="a second loop in another process at the same time (both printed)")
    args = p.parse_args(argv)
    partner = None
    if args.pair:
        cmd = [sys.executable, os.path.abspath(__file__), "--seconds", str(args.seconds),
               "--busy-ms", str(args.busy_ms), "--quiet-header"]
        if args.cpu is not None:
            cmd += ["--cpu", str((args.cpu + 1) % max(os.cpu_count() or 1, 1))]
        if args.rt_priority is not None:
            cmd += ["--rt-priority", str(args.rt_priority)]
        partner = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    applied = realtime_setup(args.cpu, args.rt_priority)
    period, busy = 1_000_000, int(args.busy_ms * 1e6)
    n = int(args.seconds * 1000)
    late = np.zeros(n, dtype=np.int64)
    steal0 = steal_ms(args.cpu)
    t = time.perf_counter_ns()
    for k in range(n):
        target = t + (k + 1) * period
        now = wait_until(target, 200_000)
        late[k] = now - target
        end = now + busy
        while time.perf_counter_ns() < end:
            pass
    ms = late / 1e6
    if not args.quiet_header:
        print(format_machine_header())
    late_ticks = np.flatnonzero(ms > 0.1)
    starts = late_ticks[np.r_[True, np.diff(late_ticks) > 20]] if late_ticks.size else late_ticks
    interval = (f"{np.median(np.diff(starts)) / 1000:.2f} s" if starts.size > 1 else "-")
    print(f"{n} ticks ({applied}): wake-ups late > 0.1 ms {(ms > 0.1).sum()}, > 1 ms "
          f"{(ms > 1).sum()}; median {np.median(ms):.4f}, p99 {np.percentile(ms, 99):.4f}, max "
          f"{ms.max():.2f} ms; {starts.size} bursts, median {interval} apart; steal "
          f"{steal_ms(args.cpu) - steal0} ms", flush=True)
    if partner is not None:
        out, _ = partner.communicate()
        print("the second loop: " + out.strip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
