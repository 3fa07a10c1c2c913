"""A control loop of one's own against a robot driver: ``hidyn sim-server`` in another process.

On a robot the controller talks to the robot's driver with two calls: ``read()`` returns the
latest sensor sample (never blocking; the same sample again when nothing new came) and
``write(tau, seq)`` sends the joint torques [N m] computed from sample ``seq``. Here the
driver is ``hidyn sim-server`` (MuJoCo stepped at 1 kHz wall clock, over shared memory),
started by this script as a subprocess unless ``--endpoint`` names one already running. The
loop answers every new sample: sensor readings -> state estimate -> controller -> torques.
At the end it hands the robot to the driver's safe mode (joint damping), stops the server
with SIGINT and prints what both sides counted.

    python examples/driver_loop.py --duration 3
    python examples/driver_loop.py --duration 5 --scenario push   # pushed 1 s after the start

The loop here is the bare minimum. ``hidyn control`` (``hidyn.experiments.realtime.
WallClockRunner``) runs the same steps aligned with the driver's tick grid, holds the last
command over a stale sample, requests the safe mode when the link goes quiet, and counts every
irregularity; see docs/robot-driver.md.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections import Counter

from hidyn.experiments.loop import ControlSide
from hidyn.experiments.realtime import initial_configuration
from hidyn.model import load_robot
from hidyn.sim import Conditions
from hidyn.sim.links import connect
from hidyn.sim.shm import Layout, TruthTap


def start_server(endpoint: str, args) -> subprocess.Popen:
    """``hidyn sim-server`` in a subprocess; its own ``--duration`` bounds it should this
    script die without stopping it."""
    command = [sys.executable, "-m", "hidyn.cli", "sim-server", "--endpoint", endpoint,
               "--robot", args.robot, "--scenario", args.scenario,
               "--watchdog-ms", str(args.watchdog_ms), "--duration", str(args.duration + 120)]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop_server(server: subprocess.Popen) -> str:
    """Stop the server with SIGINT (as Ctrl-C: it closes its shared memory) and return what
    it printed."""
    if server.poll() is None:
        server.send_signal(signal.SIGINT)
    try:
        out, _ = server.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        server.kill()
        out, _ = server.communicate()
    return out


def control_loop(robot, io, duration: float) -> dict:
    """Answer every new sample of ``io`` for ``duration`` [s] of wall time."""
    # the estimator (leg kinematics + IMU) and the controller (the paper's Table II stack)
    control = ControlSide(robot, Conditions.real(), imu_in_base=io.imu_in_base)
    # the driver holds the robot until the first command: start the controller where the
    # first sample says the robot is, before the timed loop
    sample = io.read()
    while sample.readings is None:
        time.sleep(0.001)
        sample = io.read()
    control.start(initial_configuration(robot, sample.readings, io.imu_in_base), dt=1e-3)
    last_seq, answered, missed, modes = sample.seq - 1, 0, 0, Counter()
    end = time.perf_counter() + duration
    while time.perf_counter() < end:
        sample = io.read()
        if sample.readings is None or sample.seq <= last_seq:  # nothing new yet
            os.sched_yield()
            continue
        if answered and sample.seq > last_seq + 1:
            missed += sample.seq - last_seq - 1  # samples that came while we computed
        out, _com_des, _times = control.control(sample.readings, sample.readings.time)
        io.write(out.tau, sample.seq)  # the driver applies it at its next tick
        last_seq, answered = sample.seq, answered + 1
        modes[str(out.mode.value)] += 1
    return {"answered": answered, "missed": missed, "modes": dict(modes)}


def drive(robot, endpoint: str, duration: float):
    """Connect to the driver at ``endpoint``, run :func:`control_loop`, hand the robot over to
    the driver's safe mode; returns the loop's counts and the driver's last truth record."""
    # the controller's end of the link; waits for the driver to appear (it loads its model)
    layout = Layout(nj=robot.model.nq - 7, na=robot.na, nc=len(robot.contacts))
    io = connect(endpoint, robot.name, tuple(c.frame for c in robot.contacts), layout,
                 timeout_s=120.0)
    truth = TruthTap(io)  # the simulator's true state, for this report only
    try:
        stats = control_loop(robot, io, duration)
        final = truth.read()
        io.damp()  # hand the robot over to the driver's safe mode (joint damping)
    finally:
        io.close()
    return stats, final


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--duration", type=float, default=3.0, help="control time [s]")
    parser.add_argument("--robot", default="sarcos-lower-body")
    parser.add_argument("--scenario", default="stand", choices=["stand", "push"])
    parser.add_argument("--endpoint", help="a running driver's endpoint (default: start one)")
    parser.add_argument("--watchdog-ms", type=float, default=200.0,
                        help="the started server's watchdog [ms]: a shared, loaded machine may "
                        "hold this process back for tens of ms")
    args = parser.parse_args(argv)

    robot = load_robot(args.robot)
    endpoint = args.endpoint or f"shm://example-{os.getpid()}"
    server = None if args.endpoint else start_server(endpoint, args)
    print(f"driver at {endpoint} ({'started here' if server else 'running'})", flush=True)
    try:
        stats, final = drive(robot, endpoint, args.duration)
    except BaseException:
        if server is not None:  # what the server said, e.g. why it did not start
            sys.stderr.write(stop_server(server))
        raise
    printed = stop_server(server) if server is not None else ""

    print(f"controller: answered {stats['answered']} samples in {args.duration:g} s, "
          f"{stats['missed']} missed; modes {stats['modes']}")
    if final is not None:
        height = final.base_q[2]
        print(f"pelvis height at the end {height:.3f} m (reference "
              f"{robot.reference_q[2]:.3f} m); driver: "
              f"{final.counter('commands')} commands, {final.counter('late_commands')} late, "
              f"{final.counter('watchdog_trips')} watchdog trips")
    for line in printed.splitlines():
        if line.startswith("sim-server stopped"):
            print(line)
    return 0 if stats["answered"] > 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
