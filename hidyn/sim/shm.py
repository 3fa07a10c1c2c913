"""Shared-memory transport between a robot driver process and a controller on the same host.

One POSIX shared-memory segment per endpoint (``shm://NAME`` -> ``/dev/shm/hidyn-NAME``),
created by the driver (:class:`ShmDriverEnd`, used by :class:`hidyn.sim.sim_server.SimServer`)
and opened by the controller (:class:`RemoteRobot`, a :class:`hidyn.sim.robot_io.RobotInterface`).
It holds a header (sizes, the driver's epoch and clock grid, the IMU placement) and three
blocks, each with one writer:

- samples (driver -> controller): sequence number, host-clock stamp, the sensor readings;
- truth (driver -> evaluation): the plant's true state and the driver's counters, for metrics
  only (the controller never reads it; :class:`TruthTap` does);
- commands (controller -> driver): the sample the command answers, its stamp, a damping
  request and the torques.

Each block is a seqlock: the writer makes its counter odd, writes, makes it even; a reader
copies and retries when the counter was odd or moved. The stores and loads of numpy's copies
keep their program order on x86-64 (total store order); other architectures would need
fences. Nothing blocks: a reader that cannot get a consistent copy after a bounded number of
tries reports no new data.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, HidynError
from hidyn.sim.robot_io import Sample
from hidyn.sim.sensors import SensorReadings

MAGIC = 0x6869_6479_6E31  # "hidyn1"
VERSION = 2  # 2: the late_commands counter; samples published at the grid point
_HEADER_INTS = 16
_HEADER_FLOATS = 8
_NAME_BYTES = 64

#: driver modes published in the truth block
MODE_WAITING, MODE_RUNNING, MODE_DAMPING = 0, 1, 2
MODE_NAMES = {MODE_WAITING: "waiting", MODE_RUNNING: "running", MODE_DAMPING: "damping"}
#: the driver's counters in the truth block, in order
DRIVER_COUNTERS = ("watchdog_trips", "overruns", "ticks", "commands", "damping_ticks",
                   "stale_commands", "damp_requests", "late_commands")


class TransportError(HidynError):
    """The endpoint is malformed, absent, or its layout does not match the robot."""


def segment_name(endpoint: str) -> str:
    """The shared-memory name of an endpoint ``shm://NAME`` (or a bare NAME).

    Raises:
        ConfigurationError: another scheme, or an empty name.
    """
    name = endpoint
    if "://" in endpoint:
        scheme, name = endpoint.split("://", 1)
        if scheme != "shm":
            raise ConfigurationError(
                f"endpoint {endpoint!r}: use shm://NAME (shared memory on this host) or "
                "zenoh://KEY (eclipse-zenoh, another host too)")
    if not name or "/" in name:
        raise ConfigurationError(f"endpoint {endpoint!r}: the name must be non-empty, without '/'")
    return f"hidyn-{name}"


@dataclass(frozen=True)
class Layout:
    """Sizes of one robot's blocks (joints in Pinocchio order, actuated joints, contacts)."""

    nj: int
    na: int
    nc: int

    @property
    def sample_size(self) -> int:
        # seq, stamp, time, q, v, tau, gyro, acc, quat, wrenches, mocap flag, mocap q, mocap v
        return 3 + 2 * self.nj + self.na + 3 + 3 + 4 + 6 * self.nc + 1 + 7 + 6

    @property
    def truth_size(self) -> int:
        # seq, time, mode, com, com_vel, momentum, base q, tau applied, push, cop, soles, slip,
        # the driver's counters (DRIVER_COUNTERS), the last answer's round trip on the driver's
        # side [ns] (the sample's publication -> the grid point that took its answer: about a
        # period by design, not the link's time; that is measured by the controller's end)
        return (3 + 3 + 3 + 6 + 7 + self.na + 3 + 2 * self.nc + 3 * self.nc + self.nc
                + len(DRIVER_COUNTERS) + 1)

    @property
    def command_size(self) -> int:
        return 3 + self.na  # answered seq, stamp, damp flag, tau

    def offsets(self) -> tuple[int, int, int, int]:
        head = 8 * (_HEADER_INTS + _HEADER_FLOATS) + _NAME_BYTES
        sample = head
        truth = sample + 8 * (1 + self.sample_size)
        command = truth + 8 * (1 + self.truth_size)
        end = command + 8 * (1 + self.command_size)
        return sample, truth, command, end


class _Block:
    """A seqlock-protected float64 block in a shared buffer (one writer)."""

    def __init__(self, buf, offset: int, size: int) -> None:
        self.counter = np.ndarray((1,), np.int64, buf, offset)
        self.data = np.ndarray((size,), np.float64, buf, offset + 8)
        self.copy = np.zeros(size)

    def write(self, values: np.ndarray) -> None:
        c = int(self.counter[0])
        self.counter[0] = c + 1
        self.data[:] = values
        self.counter[0] = c + 2

    def read(self, tries: int = 64) -> int:
        """Copy the block into ``self.copy``; returns its (even) counter, or -1 if torn."""
        for _ in range(tries):
            c1 = int(self.counter[0])
            if c1 & 1:
                continue
            self.copy[:] = self.data
            if int(self.counter[0]) == c1:
                return c1
        return -1

    def version(self) -> int:
        return int(self.counter[0])


class _Segment:
    """The mapped segment: header views and the three blocks."""

    def __init__(self, shm: shared_memory.SharedMemory, layout: Layout) -> None:
        self.shm = shm
        self.layout = layout
        buf = shm.buf
        self.ints = np.ndarray((_HEADER_INTS,), np.int64, buf, 0)
        self.floats = np.ndarray((_HEADER_FLOATS,), np.float64, buf, 8 * _HEADER_INTS)
        self.name_bytes = np.ndarray((_NAME_BYTES,), np.uint8, buf, 8 * (_HEADER_INTS + _HEADER_FLOATS))
        s, t, c, _ = layout.offsets()
        self.sample = _Block(buf, s, layout.sample_size)
        self.truth = _Block(buf, t, layout.truth_size)
        self.command = _Block(buf, c, layout.command_size)

    @property
    def epoch(self) -> int:
        return int(self.ints[5])

    def close(self) -> None:
        # drop the numpy views before unmapping (memoryview exports)
        for name in ("ints", "floats", "name_bytes", "sample", "truth", "command"):
            self.__dict__.pop(name, None)
        try:
            self.shm.close()
        except BufferError:  # a view still alive somewhere: the mapping goes with the process
            pass


class ShmDriverEnd:
    """The driver's end: creates the segment (replacing a stale one of a crashed driver).

    Args:
        endpoint: ``shm://NAME``.
        robot_name: written into the header (a controller for another robot is refused).
        layout: block sizes.
        imu_in_base: IMU placement in the base frame (published with the robot description).
        period_ns: the driver's tick period [ns]; ``t0_ns`` of its grid is set by :meth:`start`.
    """

    def __init__(self, endpoint: str, robot_name: str, layout: Layout, imu_in_base: pin.SE3,
                 period_ns: int) -> None:
        self.name = segment_name(endpoint)
        size = layout.offsets()[3]
        try:
            old = shared_memory.SharedMemory(name=self.name)
            old.close()
            old.unlink()
        except FileNotFoundError:
            pass
        self.shm = shared_memory.SharedMemory(name=self.name, create=True, size=size)
        self.seg = _Segment(self.shm, layout)
        self.layout = layout
        ints = self.seg.ints
        ints[:] = 0
        ints[0], ints[1] = MAGIC, VERSION
        ints[2], ints[3], ints[4] = layout.nj, layout.na, layout.nc
        ints[5] = int.from_bytes(os.urandom(7), "little")  # epoch: a new one per driver start
        ints[6] = os.getpid()
        ints[8] = period_ns
        q = pin.SE3ToXYZQUAT(imu_in_base)
        self.seg.floats[:7] = q
        raw = robot_name.encode()[:_NAME_BYTES]
        self.seg.name_bytes[:] = 0
        self.seg.name_bytes[: len(raw)] = np.frombuffer(raw, np.uint8)
        self._command_version = self.seg.command.version()

    @property
    def epoch(self) -> int:
        return self.seg.epoch

    def set_grid(self, t0_ns: int) -> None:
        """Publish the start of the driver's tick grid (host monotonic clock) [ns]."""
        self.seg.ints[7] = t0_ns

    def publish_sample(self, values: np.ndarray) -> None:
        self.seg.sample.write(values)

    def publish_truth(self, values: np.ndarray) -> None:
        self.seg.truth.write(values)

    def poll_command(self) -> np.ndarray | None:
        """The newest command if one arrived since the last poll (a view, valid until the
        next poll), else None."""
        version = self.seg.command.version()
        if version == self._command_version or version & 1:
            return None
        got = self.seg.command.read()
        if got < 0:
            return None
        self._command_version = got
        return self.seg.command.copy

    def close(self) -> None:
        self.seg.close()
        try:
            self.shm.unlink()
        except FileNotFoundError:
            pass


def _attach(name: str) -> shared_memory.SharedMemory:
    shm = shared_memory.SharedMemory(name=name)
    # Python < 3.13 registers attached segments with the resource tracker, which would unlink
    # the driver's segment when this process exits: the driver owns it
    resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    return shm


def pack_readings(out: np.ndarray, seq: int, stamp_ns: int, r: SensorReadings,
                  frames: tuple[str, ...]) -> None:
    """Write one sample into a flat array of the sample block's layout (driver side)."""
    nj, na = len(r.joint_position), len(r.joint_torque)
    out[0], out[1], out[2] = seq, stamp_ns, r.time
    i = 3
    out[i:i + nj] = r.joint_position
    i += nj
    out[i:i + nj] = r.joint_velocity
    i += nj
    out[i:i + na] = r.joint_torque
    i += na
    out[i:i + 3] = r.imu_angular_velocity
    out[i + 3:i + 6] = r.imu_linear_acceleration
    out[i + 6:i + 10] = r.imu_orientation
    i += 10
    for f in frames:
        out[i:i + 6] = r.foot_wrench[f]
        i += 6
    if r.mocap_q is not None:
        out[i] = 1.0
        out[i + 1:i + 8] = r.mocap_q
        out[i + 8:i + 14] = r.mocap_v
    else:
        out[i] = 0.0


def unpack_readings(a: np.ndarray, layout: Layout, frames: tuple[str, ...]) -> Sample:
    """The :class:`Sample` in a flat sample-block array (controller side; copies)."""
    nj, na = layout.nj, layout.na
    i = 3
    q = a[i:i + nj].copy()
    i += nj
    v = a[i:i + nj].copy()
    i += nj
    tau = a[i:i + na].copy()
    i += na
    gyro, acc, quat = a[i:i + 3].copy(), a[i + 3:i + 6].copy(), a[i + 6:i + 10].copy()
    i += 10
    wrenches = {}
    for f in frames:
        wrenches[f] = a[i:i + 6].copy()
        i += 6
    mocap_q = mocap_v = None
    if a[i] > 0.5:
        mocap_q, mocap_v = a[i + 1:i + 8].copy(), a[i + 8:i + 14].copy()
    readings = SensorReadings(time=float(a[2]), joint_position=q, joint_velocity=v,
                              joint_torque=tau, imu_angular_velocity=gyro,
                              imu_linear_acceleration=acc, imu_orientation=quat,
                              foot_wrench=wrenches, mocap_q=mocap_q, mocap_v=mocap_v)
    return Sample(readings, int(a[0]), int(a[1]))


class RemoteRobot:
    """The controller's end of ``shm://NAME``: a :class:`~hidyn.sim.robot_io.RobotInterface`.

    ``read`` never blocks: it returns the newest sample (the previous one again when nothing
    new arrived, or ``Sample(None, -1, 0)`` before the first). When the driver's epoch changes
    (a restarted driver) :attr:`epoch_changes` counts it; while nothing new arrives for
    ``reattach_ms`` the segment is reopened by name every ``reattach_ms`` (a driver that
    restarted has a new segment under the same name).

    Args:
        endpoint: ``shm://NAME``.
        robot_name: the robot the controller models (must match the driver's).
        frames: the sole frames, in the robot's contact order.
        layout: the robot's block sizes.
        timeout_s: how long the constructor waits for the driver to appear [s].
        reattach_ms: silence after which the segment is reopened [ms].

    Raises:
        TransportError: no driver at the endpoint within ``timeout_s``, or one for another robot.
    """

    def __init__(self, endpoint: str, robot_name: str, frames: tuple[str, ...], layout: Layout,
                 timeout_s: float = 10.0, reattach_ms: float = 50.0) -> None:
        self.name = segment_name(endpoint)
        self.robot_name = robot_name
        self.frames = tuple(frames)
        self.layout = layout
        self.reattach_ns = int(reattach_ms * 1e6)
        self.seg: _Segment | None = None
        self.epoch_changes = 0
        self._last = Sample(None, -1, 0)
        self._last_version = -1
        self._last_new_ns = time.perf_counter_ns()
        self._last_try_ns = 0
        self._command = np.zeros(layout.command_size)
        deadline = time.monotonic() + timeout_s
        while not self._open():
            if time.monotonic() > deadline:
                raise TransportError(f"no robot driver at {endpoint!r} ({self.name}) after "
                                     f"{timeout_s:g} s: start one with `hidyn sim-server`")
            time.sleep(0.02)
        self.epoch = self.seg.epoch  # type: ignore[union-attr]

    def _open(self) -> bool:
        try:
            shm = _attach(self.name)
        except FileNotFoundError:
            return False
        if shm.size < self.layout.offsets()[3]:
            shm.close()
            return False
        seg = _Segment(shm, self.layout)
        ints = seg.ints
        if int(ints[0]) != MAGIC or int(ints[7]) == 0:  # not initialised yet
            seg.close()
            return False
        if int(ints[1]) != VERSION:
            version = int(ints[1])
            seg.close()
            raise TransportError(f"the driver at {self.name} speaks layout version {version}, "
                                 f"this controller {VERSION}: run both from the same hidyn")
        name = bytes(seg.name_bytes).rstrip(b"\0").decode()
        sizes = (int(ints[2]), int(ints[3]), int(ints[4]))
        if name != self.robot_name or sizes != (self.layout.nj, self.layout.na, self.layout.nc):
            seg.close()
            raise TransportError(f"the driver at {self.name} runs {name!r} with (joints, "
                                 f"actuated, contacts) = {sizes}; this controller models "
                                 f"{self.robot_name!r} with {(self.layout.nj, self.layout.na, self.layout.nc)}")
        if self.seg is not None:
            self.seg.close()
        self.seg = seg
        self._last_version = -1
        return True

    @property
    def imu_in_base(self) -> pin.SE3:
        """The IMU placement the driver publishes."""
        return pin.XYZQUATToSE3(self.seg.floats[:7].copy())  # type: ignore[union-attr]

    @property
    def grid(self) -> tuple[int, int]:
        """(t0_ns, period_ns) of the driver's tick grid on the host monotonic clock."""
        return int(self.seg.ints[7]), int(self.seg.ints[8])  # type: ignore[union-attr]

    def _maybe_reattach(self, now: int) -> None:
        if now - self._last_new_ns < self.reattach_ns or now - self._last_try_ns < self.reattach_ns:
            return
        self._last_try_ns = now
        old = self.epoch
        try:
            if self._open() and self.seg.epoch != old:  # type: ignore[union-attr]
                self.epoch = self.seg.epoch  # type: ignore[union-attr]
                self.epoch_changes += 1
        except TransportError:
            pass

    def read(self) -> Sample:
        block = self.seg.sample  # type: ignore[union-attr]
        version = block.version()
        now = time.perf_counter_ns()
        if version != self._last_version and not version & 1 and version > 0:
            got = block.read()
            if got > 0:
                self._last_version = got
                self._last_new_ns = now
                self._last = unpack_readings(block.copy, self.layout, self.frames)
                return self._last
        self._maybe_reattach(now)
        return self._last

    def write(self, tau: np.ndarray, seq: int) -> None:
        c = self._command
        c[0], c[1], c[2] = seq, time.perf_counter_ns(), 0.0
        c[3:] = tau
        self.seg.command.write(c)  # type: ignore[union-attr]

    def damp(self) -> None:
        """Ask the driver for its safe mode (joint damping) until the next torque command."""
        c = self._command
        c[0], c[1], c[2] = -1, time.perf_counter_ns(), 1.0
        c[3:] = 0.0
        self.seg.command.write(c)  # type: ignore[union-attr]

    def read_truth(self) -> np.ndarray | None:
        """The driver's truth block (for metrics only; a view, valid until the next call), or
        None (no segment, or a torn read)."""
        seg = self.seg
        if seg is None or seg.truth.read() < 0:
            return None
        return seg.truth.copy

    def close(self) -> None:
        if self.seg is not None:
            self.seg.close()
            self.seg = None


@dataclass
class Truth:
    """One truth record (the plant's state and the driver's counters), for evaluation only."""

    seq: int
    time: float
    mode: int
    com: np.ndarray
    com_vel: np.ndarray
    momentum: np.ndarray
    base_q: np.ndarray
    tau_applied: np.ndarray
    push_force: np.ndarray
    cop: np.ndarray      # (nc, 2) sole frame, NaN where unloaded [m]
    soles: np.ndarray    # (nc, 3) world [m]
    slip: np.ndarray     # (nc,) accumulated foot slip [m]
    counters: np.ndarray  # DRIVER_COUNTERS
    round_trip_ns: float

    def counter(self, name: str) -> int:
        """One of the driver's counters (:data:`DRIVER_COUNTERS`) by name.

        Raises:
            KeyError: not a counter's name.
        """
        try:
            return int(self.counters[DRIVER_COUNTERS.index(name)])
        except ValueError:
            raise KeyError(f"{name!r} is not one of the driver's counters "
                           f"{DRIVER_COUNTERS}") from None


def truth_slices(layout: Layout) -> dict[str, slice]:
    """Where each field sits in the truth block."""
    sizes = [("seq", 1), ("time", 1), ("mode", 1), ("com", 3), ("com_vel", 3), ("momentum", 6),
             ("base_q", 7), ("tau_applied", layout.na), ("push_force", 3), ("cop", 2 * layout.nc),
             ("soles", 3 * layout.nc), ("slip", layout.nc), ("counters", len(DRIVER_COUNTERS)),
             ("round_trip_ns", 1)]
    out, i = {}, 0
    for key, n in sizes:
        out[key] = slice(i, i + n)
        i += n
    return out


class TruthTap:
    """Reads the driver's truth block (for logging and metrics, never for control).

    The block is also how a supervisor (or a test) sees the driver's events without timing
    them: its ``mode`` and counters change at the driver's tick where the event happened, e.g.
    the first command of a controller (``commands`` > 0, mode running), a watchdog trip
    (``watchdog_trips`` + 1, mode damping) and the return to torque control (mode running,
    ``damping_ticks`` stops growing). :meth:`wait` polls it until a condition holds.

    Args:
        robot: the controller's end of the link (:class:`RemoteRobot`, or anything with
            ``layout`` and ``read_truth() -> array | None``).
    """

    def __init__(self, robot) -> None:
        self.robot = robot
        self.slices = truth_slices(robot.layout)

    def read(self) -> Truth | None:
        a = self.robot.read_truth()
        if a is None:
            return None
        s, nc = self.slices, self.robot.layout.nc
        return Truth(int(a[0]), float(a[1]), int(a[2]), a[s["com"]].copy(), a[s["com_vel"]].copy(),
                     a[s["momentum"]].copy(), a[s["base_q"]].copy(), a[s["tau_applied"]].copy(),
                     a[s["push_force"]].copy(), a[s["cop"]].reshape(nc, 2).copy(),
                     a[s["soles"]].reshape(nc, 3).copy(), a[s["slip"]].copy(),
                     a[s["counters"]].copy(), float(a[s["round_trip_ns"]][0]))

    def wait(self, condition, timeout_s: float, poll_s: float = 0.002) -> Truth:
        """Poll the truth block until ``condition(truth)`` holds; returns that record.

        Args:
            condition: ``f(Truth) -> bool``.
            timeout_s: give up after this long [s].
            poll_s: sleep between reads [s].

        Raises:
            TimeoutError: the condition did not hold within ``timeout_s`` (the message has the
                last record's mode and counters).
        """
        deadline = time.monotonic() + timeout_s
        last = None
        while True:
            truth = self.read()
            if truth is not None:
                last = truth
                if condition(truth):
                    return truth
            if time.monotonic() > deadline:
                state = ("no truth record" if last is None else
                         f"mode {MODE_NAMES.get(last.mode, last.mode)}, counters "
                         + ", ".join(f"{n} {int(v)}" for n, v in zip(DRIVER_COUNTERS,
                                                                     last.counters)))
                raise TimeoutError(f"the driver's condition did not hold within {timeout_s:g} s "
                                   f"({state})")
            time.sleep(poll_s)


__all__ = [
    "DRIVER_COUNTERS",
    "MODE_NAMES",
    "Layout",
    "RemoteRobot",
    "ShmDriverEnd",
    "TransportError",
    "Truth",
    "TruthTap",
    "pack_readings",
    "segment_name",
    "truth_slices",
    "unpack_readings",
]
