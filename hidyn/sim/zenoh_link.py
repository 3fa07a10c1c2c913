"""The driver <-> controller link over Zenoh (``zenoh://KEY``), for a driver on another host.

The same blocks as the shared-memory link (:mod:`hidyn.sim.shm`: sample, truth, command, same
layouts), carried by eclipse-zenoh (``pip install hidyn[zenoh]``) under one key prefix:

- ``KEY/sample``, ``KEY/truth`` (driver -> controller): the driver's epoch (int64) then the
  block's float64 values;
- ``KEY/command`` (controller -> driver): the command block's float64 values;
- ``KEY/info`` (a queryable of the driver): robot name, sizes, layout version, epoch, tick
  period and IMU placement, as JSON.

Endpoints: ``zenoh://KEY`` (peer mode; peers on one network find each other by multicast
scouting) with optional parameters ``?listen=tcp/0.0.0.0:7447`` (the driver's side) and
``?connect=tcp/HOST:7447`` (the controller's side), several separated by ``,``; with either one,
multicast scouting is switched off so the two ends meet only where they are told to.

The hosts' clocks are not shared: the controller's end stamps each sample with its own arrival
time, has no driver grid (``grid`` is None), and :class:`~hidyn.experiments.realtime.WallClockRunner`
follows the samples' arrivals.
"""

from __future__ import annotations

import json
import os
import time
from urllib.parse import parse_qs

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError
from hidyn.sim.robot_io import Sample
from hidyn.sim.shm import MAGIC, VERSION, Layout, TransportError, unpack_readings


def parse_endpoint(endpoint: str) -> tuple[str, dict[str, list[str]]]:
    """(key prefix, {"listen": [...], "connect": [...]}) of ``zenoh://KEY?listen=..&connect=..``
    (or ``zenoh/KEY``).

    Raises:
        ConfigurationError: another scheme, an empty key, or an unknown parameter.
    """
    if endpoint.startswith("zenoh://"):
        rest = endpoint[len("zenoh://"):]
    elif endpoint.startswith("zenoh/"):
        rest = endpoint[len("zenoh/"):]
    else:
        raise ConfigurationError(f"endpoint {endpoint!r} is not zenoh://KEY")
    key, _, query = rest.partition("?")
    key = key.strip("/")
    if not key or any(c in key for c in "*$#"):
        raise ConfigurationError(f"endpoint {endpoint!r}: the key must be non-empty, without "
                                 "wildcards")
    params = parse_qs(query, keep_blank_values=False) if query else {}
    unknown = set(params) - {"listen", "connect"}
    if unknown:
        raise ConfigurationError(f"endpoint {endpoint!r}: unknown parameters {sorted(unknown)} "
                                 "(use listen=, connect=)")
    out = {name: [e for v in params.get(name, []) for e in v.split(",") if e]
           for name in ("listen", "connect")}
    return key, out


def _zenoh():
    try:
        import zenoh
    except ImportError as e:
        raise ConfigurationError("the zenoh:// link needs eclipse-zenoh: pip install "
                                 "'hidyn[zenoh]'") from e
    return zenoh


def _open_session(params: dict[str, list[str]]):
    zenoh = _zenoh()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    if params["listen"]:
        conf.insert_json5("listen/endpoints", json.dumps(params["listen"]))
    if params["connect"]:
        conf.insert_json5("connect/endpoints", json.dumps(params["connect"]))
    if params["listen"] or params["connect"]:
        conf.insert_json5("scouting/multicast/enabled", "false")
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise TransportError(f"cannot open a zenoh session ({params}): {e}") from e


class ZenohDriverEnd:
    """The driver's end of ``zenoh://KEY`` (same calls as :class:`hidyn.sim.shm.ShmDriverEnd`).

    Args:
        endpoint: ``zenoh://KEY[?listen=...]``.
        robot_name: published in the info (a controller for another robot is refused).
        layout: block sizes.
        imu_in_base: IMU placement in the base frame.
        period_ns: the driver's tick period [ns].
    """

    def __init__(self, endpoint: str, robot_name: str, layout: Layout, imu_in_base: pin.SE3,
                 period_ns: int) -> None:
        zenoh = _zenoh()
        self.key, params = parse_endpoint(endpoint)
        self.layout = layout
        self._epoch = int.from_bytes(os.urandom(7), "little")
        self._info = {"magic": MAGIC, "version": VERSION, "robot": robot_name, "nj": layout.nj,
                      "na": layout.na, "nc": layout.nc, "epoch": self._epoch, "pid": os.getpid(),
                      "period_ns": int(period_ns),
                      "imu_in_base": [float(x) for x in pin.SE3ToXYZQUAT(imu_in_base)]}
        self.session = _open_session(params)
        fast = {"congestion_control": zenoh.CongestionControl.DROP, "express": True}
        self._sample_pub = self.session.declare_publisher(f"{self.key}/sample", **fast)
        self._truth_pub = self.session.declare_publisher(f"{self.key}/truth", **fast)
        self._sample_buf = np.zeros(1 + layout.sample_size)
        self._truth_buf = np.zeros(1 + layout.truth_size)
        self._sample_buf.view(np.int64)[0] = self._epoch
        self._truth_buf.view(np.int64)[0] = self._epoch
        # the newest command waits in zenoh's ring (no Python callback: a callback needs the
        # interpreter lock, which a polling loop rarely hands over)
        self._command_sub = self.session.declare_subscriber(f"{self.key}/command",
                                                            zenoh.handlers.RingChannel(1))
        self._info_queryable = self.session.declare_queryable(f"{self.key}/info", self._on_info)

    @property
    def epoch(self) -> int:
        return self._epoch

    def _on_info(self, query) -> None:  # a zenoh thread
        query.reply(f"{self.key}/info", json.dumps(self._info))

    def set_grid(self, t0_ns: int) -> None:
        """Kept for the shared-memory end's interface: the grid is on this host's clock only."""
        self._info["grid_t0_ns"] = int(t0_ns)

    def publish_sample(self, values: np.ndarray) -> None:
        self._sample_buf[1:] = values
        self._sample_pub.put(self._sample_buf.tobytes())

    def publish_truth(self, values: np.ndarray) -> None:
        self._truth_buf[1:] = values
        self._truth_pub.put(self._truth_buf.tobytes())

    def poll_command(self) -> np.ndarray | None:
        """The newest command if one arrived since the last poll, else None."""
        got = self._command_sub.try_recv()
        if got is None:
            return None
        values = np.frombuffer(got.payload.to_bytes(), dtype=np.float64)
        return values if values.size == self.layout.command_size else None

    def close(self) -> None:
        try:
            self.session.close()
        except _zenoh().ZError:  # closing twice, or a session zenoh already dropped
            self.session = None


class ZenohRobot:
    """The controller's end of ``zenoh://KEY``: a :class:`~hidyn.sim.robot_io.RobotInterface`
    (same calls as :class:`hidyn.sim.shm.RemoteRobot`).

    ``read`` never blocks: it returns the newest sample, stamped with the time it was taken
    from zenoh's queue on this host (the previous one again when nothing new arrived,
    ``Sample(None, -1, 0)`` before the first). A new epoch in the samples (a restarted driver)
    is counted in :attr:`epoch_changes`. :attr:`delays_ns` keeps, per sample, that time minus
    the driver's stamp: the link's delay when both ends share a clock (one host), meaningless
    across hosts.

    Args:
        endpoint: ``zenoh://KEY[?connect=tcp/HOST:PORT]``.
        robot_name: the robot the controller models (must match the driver's).
        frames: the sole frames, in the robot's contact order.
        layout: the robot's block sizes.
        timeout_s: how long the constructor waits for the driver's info [s].

    Raises:
        TransportError: no driver answers within ``timeout_s``, or one for another robot or
            another layout version.
    """

    #: no driver grid on this host's clock: the runner follows the samples
    grid = None

    def __init__(self, endpoint: str, robot_name: str, frames: tuple[str, ...], layout: Layout,
                 timeout_s: float = 10.0) -> None:
        zenoh = _zenoh()
        self.key, params = parse_endpoint(endpoint)
        self.robot_name = robot_name
        self.frames = tuple(frames)
        self.layout = layout
        self.session = _open_session(params)
        self.epoch_changes = 0
        self._last = Sample(None, -1, 0)
        self._truth: np.ndarray | None = None
        self._command = np.zeros(layout.command_size)
        self.delays_ns = np.zeros(1 << 17, dtype=np.int64)
        self.samples_received = 0
        try:
            info = self._query_info(timeout_s)
            self._check(info)
            self.info = info
            self.epoch = int(info["epoch"])
            self._publisher = self.session.declare_publisher(
                f"{self.key}/command", congestion_control=zenoh.CongestionControl.DROP,
                express=True)
            self._sample_sub = self.session.declare_subscriber(f"{self.key}/sample",
                                                               zenoh.handlers.RingChannel(1))
            self._truth_sub = self.session.declare_subscriber(f"{self.key}/truth",
                                                              zenoh.handlers.RingChannel(1))
        except BaseException:
            self.close()
            raise

    def _query_info(self, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while True:
            for reply in self.session.get(f"{self.key}/info", timeout=1.0):
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_bytes())
            if time.monotonic() > deadline:
                raise TransportError(f"no robot driver answers at zenoh key {self.key!r} after "
                                     f"{timeout_s:g} s: start one with `hidyn sim-server "
                                     f"--endpoint zenoh://{self.key}`")
            time.sleep(0.05)

    def _check(self, info: dict) -> None:
        sizes = (int(info["nj"]), int(info["na"]), int(info["nc"]))
        mine = (self.layout.nj, self.layout.na, self.layout.nc)
        if int(info.get("magic", 0)) != MAGIC or int(info.get("version", -1)) != VERSION:
            raise TransportError(f"the driver at zenoh key {self.key!r} speaks layout version "
                                 f"{info.get('version')}, this controller {VERSION}")
        if info["robot"] != self.robot_name or sizes != mine:
            raise TransportError(f"the driver at zenoh key {self.key!r} runs {info['robot']!r} "
                                 f"with (joints, actuated, contacts) = {sizes}; this controller "
                                 f"models {self.robot_name!r} with {mine}")

    @property
    def imu_in_base(self) -> pin.SE3:
        """The IMU placement the driver publishes."""
        return pin.XYZQUATToSE3(np.array(self.info["imu_in_base"]))

    def read(self) -> Sample:
        got = self._sample_sub.try_recv()
        if got is None:
            return self._last
        arrived = time.perf_counter_ns()
        values = np.frombuffer(got.payload.to_bytes(), dtype=np.float64)
        if values.size != 1 + self.layout.sample_size:
            return self._last
        epoch = int(values[:1].view(np.int64)[0])
        if epoch != self.epoch:
            self.epoch = epoch
            self.epoch_changes += 1
        sample = unpack_readings(values[1:], self.layout, self.frames)
        self.delays_ns[self.samples_received % self.delays_ns.size] = arrived - sample.stamp_ns
        self.samples_received += 1
        self._last = Sample(sample.readings, sample.seq, arrived)
        return self._last

    def write(self, tau: np.ndarray, seq: int) -> None:
        c = self._command
        c[0], c[1], c[2] = seq, time.perf_counter_ns(), 0.0
        c[3:] = tau
        self._publisher.put(c.tobytes())

    def damp(self) -> None:
        """Ask the driver for its safe mode (joint damping) until the next torque command."""
        c = self._command
        c[0], c[1], c[2] = -1, time.perf_counter_ns(), 1.0
        c[3:] = 0.0
        self._publisher.put(c.tobytes())

    def read_truth(self) -> np.ndarray | None:
        """The newest truth block (for metrics only), or None."""
        got = self._truth_sub.try_recv()
        if got is not None:
            values = np.frombuffer(got.payload.to_bytes(), dtype=np.float64)
            if values.size == 1 + self.layout.truth_size:
                self._truth = values[1:]
        return self._truth

    def close(self) -> None:
        session, self.session = getattr(self, "session", None), None
        if session is not None:
            try:
                session.close()
            except _zenoh().ZError:  # already closed
                self.session = None


__all__ = ["ZenohDriverEnd", "ZenohRobot", "parse_endpoint"]
