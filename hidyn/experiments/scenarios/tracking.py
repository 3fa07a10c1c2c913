"""CoM tracking of a sine (Sect. IV-C, Table III, Fig. 6)."""

from __future__ import annotations

import numpy as np

from hidyn.errors import ConfigurationError
from hidyn.experiments.loop import ClosedLoop, controller_side
from hidyn.experiments.metrics import compute_metrics
from hidyn.experiments.scenarios.base import (
    SCENARIOS,
    ScenarioOptions,
    ScenarioResult,
    make_loop,
    run_phases,
    scenario,
)

TRACKING_VARIANTS = {
    # name: (frequency [Hz], amplitude forward [m], amplitude vertical [m], paper RMSE [m])
    "0.3hz": (0.3, 0.02, 0.03, 0.0058),
    "0.25hz": (0.25, 0.0, 0.06, 0.0094),
}

#: [m] sarcos-lower-body's :meth:`~hidyn.model.robot.Robot.leg_extension_headroom` (0.1258)
#: rounded down: a robot with less gets the vertical amplitude scaled by its share of it (G1
#: 0.30: 3 cm -> 8.9 mm; Talos 0.51; Alexander 0.90), the Sarcos models keep the paper's
SARCOS_LEG_HEADROOM = 0.125


@scenario("track", "CoM tracking of a sine (Sect. IV-C, Table III, Fig. 6); --variant 0.3hz|0.25hz",
          8.0, "table3-tracking")
def track(opts: ScenarioOptions) -> ScenarioResult:
    """Track x = A_x sin(wt), z = A_z sin(wt) around the standing CoM (Fig. 6)."""
    variant = opts.variant or "0.3hz"
    try:
        freq, ax, az, paper_rmse = TRACKING_VARIANTS[variant]
    except KeyError:
        raise ConfigurationError(f"unknown tracking variant {variant!r}; use {list(TRACKING_VARIANTS)}") from None
    loop = make_loop(opts, SCENARIOS["track"].stack)
    # the vertical amplitude scaled to the room the legs have to straighten (G1: 3 cm is more
    # than its CoM can rise; the Sarcos models keep the paper's)
    az *= min(1.0, loop.robot.leg_extension_headroom() / SARCOS_LEG_HEADROOM)
    base = loop.com_offset.copy()
    w = 2 * np.pi * freq
    t_start, ramp_time = 1.0, 1.0
    amplitude = np.array([ax, 0.0, az])

    def position(s: float) -> np.ndarray:
        # the amplitude fades in smoothly (C1) over ramp_time so the start is not a jump
        x = min(max(s / ramp_time, 0.0), 1.0)
        ramp = x * x * (3.0 - 2.0 * x)
        return base + amplitude * ramp * np.sin(w * max(s, 0.0))

    @controller_side  # the CoM target only: the two-process loop runs it with the controller
    def reference(lp: ClosedLoop, t: float) -> None:
        s, h = t - t_start, 1e-4
        p0, pp, pm = position(s), position(s + h), position(s - h)
        lp.set_com_target(p0, (pp - pm) / (2 * h), (pp - 2 * p0 + pm) / (h * h))

    loop.on_tick.append(reference)
    duration = opts.duration or SCENARIOS["track"].default_duration
    fell, reason = run_phases(loop, duration)
    metrics = compute_metrics(loop, fell, reason, tracking_window=(t_start + ramp_time, duration))
    metrics.update(variant=variant, frequency_hz=freq, amplitude_m=[ax, 0.0, az],
                   paper_com_rmse_m=paper_rmse)
    return ScenarioResult("track", opts, metrics, loop, {"tracking": (t_start, duration)})
