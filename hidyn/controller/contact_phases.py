"""The stack's side of a contact change: unloading a foot, capping its normal force, and
letting it take load again, smoothly (no task switched on or off in one tick).

A foot is taken out of contact in three moves: :func:`unload` has the GRF regulariser drive
its whole wrench to zero; :func:`cap_normal_force` caps its planned normal force with a hard
:class:`~hidyn.tasks.NormalForceBound` at the CoP constraints' priority, ramped by the caller
from the planned force down to 0; at 0 the contact can be removed without a jump in the
torques. Landing is the same backwards: the contact is added with its cap at 0, the cap is
ramped up, then dropped (``f_max=None``) and the foot :func:`release`-d to plain regulation.
A designed stack's minimum normal force (:class:`~hidyn.tasks.MinimumNormalForce`) exempts a
foot while it is unloaded or capped.
"""

from __future__ import annotations

from hidyn.controller.stack import Stack
from hidyn.tasks import ForceRegularizer, NormalForceBound

__all__ = ["cap_normal_force", "planned_normal_force", "regularize_moments", "release",
           "release_moments", "sync_minimum", "unload"]

#: the name of the light foot's wrench regulariser (:func:`regularize_moments`)
SWING_MOMENTS = "swing_moments"


def sync_minimum(stack: Stack, contact: str) -> None:
    """Take ``contact`` out of a designed stack's minimum normal force while the GRF
    regulariser unloads it or its normal force is capped, and back into it once neither
    holds (a minimum would hold up the load being taken off)."""
    if "minimum_normal_force" not in stack:
        return
    unloading = ("force_regularizer" in stack
                 and contact in stack.task("force_regularizer").unloading)  # type: ignore[attr-defined]
    capped = ("normal_force_bound" in stack
              and contact in stack.task("normal_force_bound").bounds)  # type: ignore[attr-defined]
    stack.task("minimum_normal_force").exempt(contact, unloading or capped)  # type: ignore[attr-defined]


def unload(stack: Stack, contact: str) -> bool:
    """Have the GRF regulariser drive the whole wrench of ``contact`` to zero (the unloading
    phase of Sect. IV-D); False if the stack has no regulariser."""
    if "force_regularizer" not in stack:
        return False
    stack.task("force_regularizer").unload(contact)  # type: ignore[attr-defined]
    sync_minimum(stack, contact)
    return True


def release(stack: Stack, contact: str) -> None:
    """Return ``contact`` from unloading to plain regularisation (and, once it is not capped,
    into a designed stack's minimum normal force)."""
    if "force_regularizer" in stack:
        stack.task("force_regularizer").release(contact)  # type: ignore[attr-defined]
        sync_minimum(stack, contact)


def cap_normal_force(stack: Stack, contact: str, f_max: float | None) -> bool:
    """Cap the planned normal force of ``contact`` at ``f_max`` [N] (None: no cap) with a
    hard :class:`~hidyn.tasks.NormalForceBound` at the priority of the CoP constraints (added
    on first use). False if the stack has no CoP constraints."""
    if "cop_constraint" not in stack:
        return False
    if "normal_force_bound" in stack or f_max is not None:
        if "normal_force_bound" not in stack:
            stack.add(NormalForceBound(), stack.priority_of("cop_constraint"))
        stack.task("normal_force_bound").set_bound(contact, f_max)  # type: ignore[attr-defined]
    sync_minimum(stack, contact)
    return True


def regularize_moments(stack: Stack, contact: str, weight: float,
                       tasks: dict | None = None) -> bool:
    """Penalise the tangential forces and moments of a lightly loaded ``contact`` with a
    regulariser of its own at the GRF regulariser's priority, with row ``weight`` (relative to
    the GRF regulariser's 1; set again if it is there); False if the stack has no GRF
    regulariser or ``weight`` is 0.

    The GRF regulariser weighs the moments of both feet alike, so a foot that carries a few
    newtons gets as large a moment as the loaded one and its CoP runs to the sole's edge (the
    foot then tips and slides). Used before a foot is unloaded and while it takes load again.
    ``tasks`` (contact -> regulariser), when given, keeps the regulariser made for each
    contact and adds the same one again next time: the stack's plan made for it then serves
    again.
    """
    if "force_regularizer" not in stack or weight <= 0.0:
        return False
    if SWING_MOMENTS in stack:
        stack.task(SWING_MOMENTS).weight = weight
        return True
    task = None if tasks is None else tasks.get(contact)
    if task is None:
        task = ForceRegularizer((contact,), name=SWING_MOMENTS)
        if tasks is not None:
            tasks[contact] = task
    stack.add(task, stack.priority_of("force_regularizer"), weight=weight)
    return True


def release_moments(stack: Stack) -> None:
    """Remove the regulariser of :func:`regularize_moments`, if there is one."""
    if SWING_MOMENTS in stack:
        stack.remove(SWING_MOMENTS)


def planned_normal_force(state, output, contact: str) -> float | None:
    """The normal force [N] a command (:class:`~hidyn.controller.output.ControlOutput`)
    planned on ``contact``, along its sole normal at ``state``; None without a command or a
    planned wrench on that contact."""
    w = None if output is None else output.wrenches.get(contact)
    if w is None:
        return None
    return float(state.frame_placement(state.contact_frame(contact)).rotation[:, 2] @ w[:3])
