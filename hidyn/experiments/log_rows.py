"""The plant's side of a closed-loop log row, written the same way by the serial loop
(:class:`hidyn.experiments.loop.ClosedLoop`) and by the plant's process of the parallel one
(:mod:`hidyn.experiments.parallel`)."""

from __future__ import annotations

import numpy as np


def record_plant_row(plant, a, k: int, rows: dict[str, int] | None, contacts, loaded: float,
                     applied: np.ndarray) -> None:
    """The plant's columns of log row ``k`` (``a``: the log's columns): true state, CoM, base
    height, applied torques, true CoPs of the loaded soles (normal force above ``loaded`` [N]),
    push force. ``rows``: contact name -> row of ``plant.sole_positions()`` (None: none)."""
    data = plant.data
    qpos = data.qpos
    a["plant_qpos"][k] = qpos
    a["plant_qvel"][k] = data.qvel
    a["com"][k] = plant.com()
    a["com_vel"][k] = plant.com_velocity()
    a["base_height"][k] = qpos[2]  # = true_q()[2]: the base height is qpos[2]
    a["tau_applied"][k] = applied
    cop_true = a["cop_true"][k]
    if rows is not None and len(rows) == len(contacts):
        wrenches = plant.sole_wrench_array(local=True)  # sole frames, about their origins
        for j, contact in enumerate(contacts):
            w = wrenches[rows[contact.name]]
            if w[2] > loaded:
                cop_true[j, 0] = -w[4] / w[2]
                cop_true[j, 1] = w[3] / w[2]
    else:
        for j, contact in enumerate(contacts):
            w = plant.foot_wrench(contact.frame, local=True)  # sole frame, about its origin
            if w[2] > loaded:
                cop_true[j, 0] = -w[4] / w[2]
                cop_true[j, 1] = w[3] / w[2]
    a["push_force"][k] = plant.push_force()


def record_com_target(loop, plant, a, k: int, rows: dict[str, int] | None, active,
                      com_offset: np.ndarray, com_des: np.ndarray) -> None:
    """The scored CoM target of log row ``k``: the target as the plant sees it, the true
    support centre of the ``active`` contacts plus the commanded offset [m] (``com_des`` when
    none is active), anchored at the true CoM of the first tick (``loop.target_bias``): the
    controller's model misses mass (model error), so its idea of where the CoM sits over the
    feet is off by a constant; the desired *motion* is what is scored."""
    if active:
        centre = np.zeros(3)
        if rows is not None and all(c in rows for c in active):
            soles = plant.sole_positions()
            for c in active:
                centre += soles[rows[c]]
        else:
            for c in active:
                centre += plant.sole_pose(loop.robot.contact(c).frame).translation
        target = centre / len(active) + com_offset
    else:
        target = com_des.copy()
    if loop.target_bias is None:
        loop.target_bias = plant.com() - target
    a["com_des"][k] = target + loop.target_bias
