"""Loop wiring: the faults of a :class:`~hidyn.sim.faults.FaultConfig` installed on a closed loop.

:func:`apply_faults` rebuilds the plant if its configuration changes (mass, delay), wraps the
sensors in :class:`~hidyn.sim.faults.FaultySensors` beneath one
:class:`~hidyn.sim.sensor_guard.GuardedSensors`, and switches the torque saturations on and off
with an ``on_tick`` hook.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hidyn.errors import FrameNotFoundError
from hidyn.experiments.loop import ClosedLoop
from hidyn.sim.faults import FaultConfig, FaultySensors, active, faulty_plant_config
from hidyn.sim.plant import Plant
from hidyn.sim.sensor_guard import GuardedSensors
from hidyn.sim.sensors import Sensors


@dataclass
class InstalledFaults:
    """What :func:`apply_faults` installed, for the report of a run."""

    config: FaultConfig
    sensors: FaultySensors
    guard: GuardedSensors | None
    saturated: dict[str, float] = field(default_factory=dict)  # joint -> limit now in force

    def summary(self) -> dict:
        """Counts of injected faults and of the guard's substitutions."""
        out = {"faults": self.config.describe(), "injected_ticks": dict(self.sensors.injected)}
        if self.guard is not None:
            out.update(guard_substituted_ticks=self.guard.substituted_ticks,
                       guard_passed_invalid_ticks=self.guard.passed_invalid_ticks,
                       guard_stale_ticks=self.guard.stale_ticks)
        return out


def apply_faults(loop: ClosedLoop, faults: FaultConfig) -> InstalledFaults:
    """Install the faults on a closed loop and reset it; call before scheduling pushes.

    The plant is rebuilt when the delay or the masses change (the loop's pushes are cleared
    by the reset anyway), ``loop.sensors`` is replaced by the fault wrapper (and the guard), and
    an ``on_tick`` hook switches the torque saturations on and off.

    Raises:
        FrameNotFoundError: a saturated joint or a spiking foot that the robot does not have
            (the message lists the valid names).
    """
    joints = list(loop.plant.mapping.actuated_joint_names)
    for s in faults.saturations:
        if s.joint not in joints:
            raise FrameNotFoundError(f"TorqueSaturation: no actuated joint {s.joint!r}; joints: {joints}")
    feet = [c.frame for c in loop.robot.contacts]
    for s in faults.force_spikes:
        if s.foot is not None and s.foot not in feet:
            raise FrameNotFoundError(f"ForceSpike: no sole frame {s.foot!r}; sole frames: {feet}")
    if faults.extra_delay_ticks or faults.mass_scale != 1.0:
        loop.plant = Plant.from_robot(loop.robot, faulty_plant_config(loop.plant.config, faults))
        loop.sensors = Sensors(loop.plant, loop.conditions.sensors)
    elif isinstance(loop.sensors, GuardedSensors):
        loop.sensors = loop.sensors.inner  # the loop's own guard: the faults go beneath one guard
    faulty = FaultySensors(loop.sensors, faults, loop.dt)
    guard = GuardedSensors(faulty, faults.guard_hold_ticks) if faults.guard else None
    loop.sensors = guard if guard is not None else faulty
    installed = InstalledFaults(faults, faulty, guard)
    if faults.saturations:
        nominal = loop.plant.torque_limits.copy()
        index = {name: k for k, name in enumerate(joints)}

        def saturate(lp: ClosedLoop, t: float) -> None:
            # the plant's limits array is also its actuator's: one write limits both
            limits = lp.plant.torque_limits
            limits[:] = nominal
            installed.saturated.clear()
            for s in faults.saturations:
                if active(s.start, s.duration, t, lp.dt):
                    k = index[s.joint]
                    limits[k] = min(limits[k], s.limit)
                    installed.saturated[s.joint] = float(limits[k])

        loop.on_tick.append(saturate)
    loop.reset()
    return installed


__all__ = ["InstalledFaults", "apply_faults"]
