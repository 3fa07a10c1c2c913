"""Which link an endpoint names: ``shm://NAME`` (shared memory on this host,
:mod:`hidyn.sim.shm`) or ``zenoh://KEY`` (eclipse-zenoh, another host too,
:mod:`hidyn.sim.zenoh_link`)."""

from __future__ import annotations

import pinocchio as pin

from hidyn.sim.shm import Layout, RemoteRobot, ShmDriverEnd


def is_zenoh(endpoint: str) -> bool:
    """Whether ``endpoint`` names a Zenoh key (``zenoh://KEY`` or ``zenoh/KEY``)."""
    return endpoint.startswith(("zenoh://", "zenoh/"))


def driver_end(endpoint: str, robot_name: str, layout: Layout, imu_in_base: pin.SE3,
               period_ns: int):
    """The driver's end of ``endpoint`` (:class:`~hidyn.sim.shm.ShmDriverEnd` or
    :class:`~hidyn.sim.zenoh_link.ZenohDriverEnd`).

    Raises:
        ConfigurationError: a malformed endpoint, or Zenoh not installed.
    """
    if is_zenoh(endpoint):
        from hidyn.sim.zenoh_link import ZenohDriverEnd

        return ZenohDriverEnd(endpoint, robot_name, layout, imu_in_base, period_ns)
    return ShmDriverEnd(endpoint, robot_name, layout, imu_in_base, period_ns)


def connect(endpoint: str, robot_name: str, frames: tuple[str, ...], layout: Layout,
            timeout_s: float = 10.0):
    """The controller's end of ``endpoint``: a :class:`~hidyn.sim.robot_io.RobotInterface`
    (:class:`~hidyn.sim.shm.RemoteRobot` or :class:`~hidyn.sim.zenoh_link.ZenohRobot`).

    Raises:
        ConfigurationError: a malformed endpoint, or Zenoh not installed.
        TransportError: no driver at the endpoint within ``timeout_s``, or one for another robot.
    """
    if is_zenoh(endpoint):
        from hidyn.sim.zenoh_link import ZenohRobot

        return ZenohRobot(endpoint, robot_name, frames, layout, timeout_s=timeout_s)
    return RemoteRobot(endpoint, robot_name, frames, layout, timeout_s=timeout_s)


__all__ = ["connect", "driver_end", "is_zenoh"]
