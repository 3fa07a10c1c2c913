"""The paper's baseline: inverse dynamics with optimal distribution of contact forces.

Herzog et al. (2014) compare their hierarchy to "a simple inverse dynamics algorithm with
contact forces optimization" (Righetti & Schaal, Humanoids 2012; Righetti et al., IJRR 2013).
One tick of that controller has two stages that do not know of each other:

1. **Desired motion, without regard to forces.** The CoM PD and the posture PD give reference
   accelerations; one weighted least squares over ``qdd`` resolves them, subject only to the
   rigid contacts ``J_c qdd + J̇_c v = 0`` (Eq. 2)::

       qdd_des = argmin ||W_com (J_com qdd + J̇_com v - ẍ_ref)||² + ||W_q (qdd - qdd_ref)||²
                 s.t.   J_c qdd + J̇_c v = 0

   solved in closed form from its KKT system (no strict hierarchy, no inequalities).
2. **Contact forces and torques for that motion.** With ``qdd_des`` fixed, Eq. 1
   ``M qdd_des + h = S^T tau + J_c^T lambda`` gives ``tau`` from its actuated rows (Eq. 14),
   while its 6 floating-base rows (Eq. 13) are the only freedom left to the wrenches::

       lambda = argmin ||W_tau tau(lambda)||² + eps ||lambda||²
                s.t.   J_{c,b}^T lambda = M_b qdd_des + h_b            (Eq. 13)
                       friction pyramids, CoP inside the soles

   solved with DAQP; the torques are then clipped to the limits.

The difference with the hierarchy is stage 1: when the desired motion asks for a CoP outside
a sole or a force outside the friction cone, stage 2 is infeasible and no wrench realises
``qdd_des``. The controller then takes the admissible wrench closest to it (Eq. 13 as a
heavily weighted cost): the command is still physical, but the robot does not do what was
planned (mode ``"degraded"``), which is why the baseline falls where the hierarchy stands.

Example:
    >>> from hidyn.model.robots import load_robot
    >>> robot = load_robot("sarcos-lower-body")
    >>> ctrl = BaselineController(robot)
    >>> out = ctrl.step(robot.reference_q, np.zeros(robot.model.nv))
    >>> out.mode
    'ok'
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hidyn.controller.output import ControlMode, ControlOutput, centre_of_pressure
from hidyn.controller.paper_stacks import StackGains
from hidyn.controller.safety import SafeCommand, SafetyConfig
from hidyn.controller.stack import Stack
from hidyn.errors import ConfigurationError, HidynError
from hidyn.model.robot import Robot
from hidyn.model.state import RobotState
from hidyn.tasks import CoMTask, ContactConstraint, CoPConstraint, FrictionPyramid, PostureTask
from hidyn.tasks.base import stack_rows
from hidyn.tasks.layout import Formulation, VariableLayout

__all__ = ["BaselineConfig", "BaselineController", "BaselineDiagnostics"]

_DAQP_EQUALITY = 5
_DAQP_LOWER_INF = -1e30
_DAQP_OK = (1, 2)  # optimal, soft optimal
_DAQP_SETTINGS = {"primal_tol": 1e-9, "dual_tol": 1e-12, "iter_limit": 1000}
_DEFAULT_SAFETY = SafetyConfig()


@dataclass(frozen=True)
class BaselineConfig:
    """Weights of the two stages of the baseline (defaults used for the paper's comparison).

    Attributes:
        com_weight: weight of the CoM acceleration rows in stage 1 [1/(m/s²)].
        posture_weight: weight of the posture rows (joints and base) in stage 1.
        torque_weight: ``W_tau`` of stage 2, scalar or (na,) [1/(N m)].
        force_weight: ``eps`` of stage 2, the small wrench regulariser [1/N].
        dynamics_slack_weight: weight of Eq. 13 when stage 2 is infeasible and the closest
            admissible wrench is taken instead.
        kkt_regularization: added to the stage-1 Hessian so that it is never singular.
    """

    com_weight: float = 1.0
    posture_weight: float = 0.1
    torque_weight: float | tuple[float, ...] = 1.0
    force_weight: float = 1e-4
    dynamics_slack_weight: float = 1e4
    kkt_regularization: float = 1e-10


@dataclass(frozen=True)
class BaselineDiagnostics:
    """What the force stage of the last valid tick did.

    Attributes:
        exit_flag: DAQP's exit flag of the force QP (1 = optimal).
        iterations: DAQP iterations.
        dynamics_feasible: True if a wrench satisfying Eq. 13 and the contact limits existed.
        dynamics_residual: [N, N m] norm of ``M_b qdd_des + h_b - J_{c,b}^T lambda`` (Eq. 13).
        contact_residual: [m/s², rad/s²] norm of ``J_c qdd_des + J̇_c v`` (Eq. 2).
        clipped_joints: actuated joints whose torque was clipped to its limit.
    """

    exit_flag: int
    iterations: int
    dynamics_feasible: bool
    dynamics_residual: float
    contact_residual: float
    clipped_joints: tuple[str, ...]


class BaselineController:
    """Inverse dynamics with contact-force optimisation (Righetti & Schaal 2012), no hierarchy.

    Same interface as :class:`~hidyn.controller.controller.Controller`, and the same
    safe-command policy (:class:`~hidyn.controller.safety.SafeCommand`, :attr:`safe_command`):
    :meth:`step` returns a :class:`~hidyn.controller.output.ControlOutput` and never raises,
    contacts are switched with :meth:`set_active_contacts`, the per-tick model is
    :attr:`state`. Its targets live in
    :attr:`stack` as named tasks (``"com"``: :class:`~hidyn.tasks.CoMTask` in kinematic mode,
    ``"posture"``: :class:`~hidyn.tasks.PostureTask`, ``"contact_constraint"``), so they are
    retargeted and reweighted as in the hierarchical stacks; :attr:`com_des` and
    :attr:`posture_reference` are shortcuts.

    Args:
        robot: the robot model (:func:`hidyn.model.robots.load_robot`).
        formulation: must be ``"reduced"``: the baseline eliminates the torques as the reduced
            formulation does (wrenches from the floating-base rows, Eq. 13; torques from the
            actuated rows, Eq. 14); there is no full formulation of it.
        backend: must be ``"daqp"`` (the force QP calls DAQP directly).
        active_contacts: contacts in contact at start (default: all of the robot's).
        time_budget_s: must be None: both stages always run, the baseline has no budget to
            honour.
        safety: fallback behaviour, as for the hierarchical controller (the fallback's damping
            and the clipping use the baseline's torque limits, ``gains.torque_limit_scale``
            times the model's).
        gains: PD gains, friction coefficient, CoP margin and torque-limit scale, shared with
            the hierarchical stacks so that both controllers are compared at equal gains
            (default: :meth:`StackGains.for_robot`, the hierarchical stacks' default; on
            ``sarcos-lower-body`` that is ``StackGains()``).
        config: the baseline's weights (default :class:`BaselineConfig()`).

    Raises:
        ConfigurationError: a formulation other than "reduced", a time budget, an unknown
            contact or backend, or a bad weight.
    """

    def __init__(
        self,
        robot: Robot,
        formulation: Formulation = "reduced",
        backend: str = "daqp",
        active_contacts: tuple[str, ...] | None = None,
        time_budget_s: float | None = None,
        safety: SafetyConfig = _DEFAULT_SAFETY,
        *,
        gains: StackGains | None = None,
        config: BaselineConfig | None = None,
    ) -> None:
        if formulation != "reduced":
            raise ConfigurationError(
                "BaselineController solves the reduced formulation only (Eq. 13 for the "
                f"wrenches, Eq. 14 for the torques): formulation must be 'reduced', got {formulation!r}"
            )
        if time_budget_s is not None:
            raise ConfigurationError(
                "BaselineController has no time budget (both stages always run): "
                f"time_budget_s must be None, got {time_budget_s!r}"
            )
        if backend != "daqp":
            raise ConfigurationError(
                f"BaselineController solves its force QP with DAQP only, got backend {backend!r}"
            )
        config = BaselineConfig() if config is None else config
        gains = StackGains.for_robot(robot) if gains is None else gains
        na = robot.model.nv - 6
        try:
            w_tau = np.broadcast_to(np.asarray(config.torque_weight, dtype=float), (na,)).copy()
        except ValueError as e:
            raise ConfigurationError(
                f"BaselineConfig.torque_weight must be a scalar or have {na} entries, "
                f"got {config.torque_weight}"
            ) from e
        if not np.isfinite(w_tau).all() or (w_tau <= 0).any():
            raise ConfigurationError(
                f"BaselineConfig.torque_weight must be > 0, got {config.torque_weight}"
            )
        for param in ("force_weight", "dynamics_slack_weight"):
            value = getattr(config, param)
            if not np.isfinite(value) or value <= 0:
                raise ConfigurationError(
                    f"BaselineConfig.{param} must be finite and > 0, got {value}"
                )
        if not np.isfinite(config.kkt_regularization) or config.kkt_regularization < 0:
            raise ConfigurationError(
                f"BaselineConfig.kkt_regularization must be finite and >= 0, got {config.kkt_regularization}"
            )
        self.gains = gains
        self.config = config
        self._w_tau_sq = w_tau**2
        self._tau_max = gains.torque_limit_scale * np.asarray(robot.torque_limits, dtype=float)
        self._cop = CoPConstraint(
            {c.name: (c.length, c.width) for c in robot.contacts}, margin=gains.cop_margin
        )
        self._friction = FrictionPyramid(mu=gains.mu)
        self.robot = robot
        self.stack = _motion_stack(robot, gains, config)
        self.formulation: Formulation = "reduced"
        self.backend = backend
        self.time_budget_s = time_budget_s
        self.safety = safety
        self.state = RobotState(robot.model, {c.name: c.frame for c in robot.contacts})
        self.na = na
        #: input check, clipping and the hold-then-damping fallback (as the Controller's)
        self.safe_command = SafeCommand(safety, robot.model, self._tau_max,
                                        robot.actuated_joint_names)
        self.setup_time_s = 0.0  # nothing compiled to load
        self._layouts: dict[tuple[str, ...], VariableLayout] = {}
        self._active: tuple[str, ...] = ()
        self.set_active_contacts(active_contacts if active_contacts is not None
                                 else tuple(c.name for c in robot.contacts))
        self.last_time = 0.0
        self.ticks = 0
        self.last_diagnostics: BaselineDiagnostics | None = None

    # ---------------------------------------------------------------- contacts
    @property
    def active_contacts(self) -> tuple[str, ...]:
        """Contacts whose wrenches are variables this tick."""
        return self._active

    def set_active_contacts(self, names) -> None:  # type: ignore[no-untyped-def]
        """Change the contact set (e.g. remove a foot after unloading it).

        Raises:
            ConfigurationError: a name that is not one of the robot's contacts.
        """
        names = self.robot.check_contact_names(names)
        if names not in self._layouts:
            self._layouts[names] = VariableLayout(self.robot.model.nv, names, "reduced")
        self._active = names

    @property
    def layout(self) -> VariableLayout:
        """The variable layout of the current contact set."""
        return self._layouts[self._active]

    def cop_in_sole(self, contact: str, wrench: np.ndarray) -> np.ndarray:
        """Centre of pressure [m] in the sole frame of a LOCAL_WORLD_ALIGNED wrench at the sole."""
        return centre_of_pressure(self.state, contact, wrench)

    # ----------------------------------------------------------------- targets
    @property
    def com_des(self) -> NDArray[np.float64] | None:
        """Desired CoM [m] (None until set or captured at the first tick)."""
        return self.stack.task("com").com_des  # type: ignore[attr-defined,no-any-return]

    @com_des.setter
    def com_des(self, value: ArrayLike) -> None:
        self.stack.task("com").com_des = value  # type: ignore[attr-defined]

    @property
    def posture_reference(self) -> NDArray[np.float64]:
        """Reference configuration of the posture task, ``(nq,)``."""
        return self.stack.task("posture").q_ref  # type: ignore[attr-defined,no-any-return]

    @posture_reference.setter
    def posture_reference(self, value: ArrayLike) -> None:
        self.stack.task("posture").q_ref = value  # type: ignore[attr-defined]

    # -------------------------------------------------------------------- tick
    def step(self, q: np.ndarray, v: np.ndarray, t: float = 0.0) -> ControlOutput:
        """Compute the joint torques for state (q, v) at time t [s]; never raises.

        Args:
            q: (nq,) configuration, Pinocchio conventions.
            v: (nv,) velocity (base in the base frame, joints).
            t: the tick's time [s]; returned as ``ControlOutput.t``.
        """
        t0 = time.perf_counter()
        self.ticks += 1
        self.last_time = float(t)
        safe = self.safe_command
        problem = safe.check_input(q, v)
        if problem:
            return safe.fallback(problem, v, t0, self.last_time)
        try:
            self.state.update(q, v)
            t1 = time.perf_counter()
            qdd, contact_residual = self._desired_accelerations()
            t2 = time.perf_counter()
            lam, tau, flag, iterations, feasible, ne_residual = self._distribute_forces(qdd)
            t3 = time.perf_counter()
        except (HidynError, np.linalg.LinAlgError, ValueError) as e:
            return safe.fallback(f"{type(e).__name__}: {e}", v, t0, self.last_time)
        if not (np.isfinite(tau).all() and np.isfinite(lam).all() and np.isfinite(qdd).all()):
            return safe.fallback("non-finite accelerations, wrenches or torques", v, t0,
                                 self.last_time)

        messages = []
        if not feasible:
            messages.append(
                f"no admissible wrench realises the desired motion (DAQP exit "
                f"{flag}); closest one taken, Eq. 13 residual {ne_residual:.3g}"
            )
        tau, names, clipped = safe.clip(tau)
        if clipped:
            messages.append(clipped)
        self.last_diagnostics = BaselineDiagnostics(
            exit_flag=flag,
            iterations=iterations,
            dynamics_feasible=feasible,
            dynamics_residual=ne_residual,
            contact_residual=contact_residual,
            clipped_joints=names,
        )
        safe.accept(tau)
        wrenches = {c: lam[6 * i : 6 * i + 6].copy() for i, c in enumerate(self._active)}
        t4 = time.perf_counter()
        return ControlOutput(
            tau=tau,
            mode=ControlMode.DEGRADED if messages else ControlMode.OK,
            message="; ".join(messages),
            qdd=qdd,
            wrenches=wrenches,
            cop={c: self.cop_in_sole(c, w) for c, w in wrenches.items()},
            timings={"model": t1 - t0, "tasks": t2 - t1, "solve": t3 - t2, "total": t4 - t0},
            t=self.last_time,
        )

    # ---------------------------------------------------------------- stage 1
    def _desired_accelerations(self) -> tuple[NDArray[np.float64], float]:
        """``qdd_des``: weighted least squares on the motion tasks s.t. Eq. 2 (KKT system).

        Returns:
            ``qdd_des`` (nv,) and the residual norm of Eq. 2 (nonzero only if the contact
            Jacobian is rank-deficient and its constraint inconsistent).

        Raises:
            ConfigurationError: a motion task gives inequalities or rows on the wrenches
                (the baseline's motion stage knows nothing of forces).
        """
        state, layout = self.state, self.layout
        nv = state.nv
        levels = self.stack.priorities()
        hard = [task.compute(state, layout) for task in levels[0]] if len(levels) > 1 else []
        soft = [task.compute(state, layout) for group in levels[1:] or levels for task in group]
        for rows in hard + soft:
            if rows.n_inequalities or (rows.B[:, nv:] != 0).any():
                raise ConfigurationError(
                    f"baseline motion task {rows.name!r} must give equalities on qdd only"
                )
        _, _, C, c = stack_rows(hard, layout.n)
        _, _, B, b = stack_rows(soft, layout.n)
        C, B = C[:, :nv], B[:, :nv]
        k = C.shape[0]
        K = np.zeros((nv + k, nv + k))
        K[:nv, :nv] = B.T @ B
        K[:nv, :nv].flat[:: nv + 1] += self.config.kkt_regularization
        K[:nv, nv:] = C.T
        K[nv:, :nv] = C
        rhs = np.concatenate([-B.T @ b, -c])
        try:
            sol = np.linalg.solve(K, rhs)
        except np.linalg.LinAlgError:  # rank-deficient contact Jacobian: least squares
            sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
        qdd = sol[:nv]
        return qdd, float(np.linalg.norm(C @ qdd + c)) if k else 0.0

    # ---------------------------------------------------------------- stage 2
    def _distribute_forces(
        self, qdd: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], int, int, bool, float]:
        """Wrenches and torques for a fixed ``qdd_des`` (Eqs. 13-14, contact limits).

        Returns:
            ``(lambda, tau, exit_flag, iterations, feasible, residual of Eq. 13)``.

        Raises:
            HidynError: the force QP failed even with Eq. 13 relaxed.
        """
        state = self.state
        contacts = self._active
        nl = 6 * len(contacts)
        J = (
            np.vstack([state.frame_jacobian(c) for c in contacts])
            if contacts
            else np.zeros((0, state.nv))
        )
        Jb_T, Ju = J[:, :6].T, J[:, 6:]
        ne_rhs = state.M[:6] @ qdd + state.h[:6]  # Eq. 13: J_{c,b}^T lambda = M_b qdd + h_b
        tau0 = state.M[6:] @ qdd + state.h[6:]  # Eq. 14: tau = tau0 - J_{c,u}^T lambda
        if nl == 0:  # flight: nothing to distribute
            return (
                np.zeros(0),
                tau0,
                1,
                0,
                bool(np.linalg.norm(ne_rhs) < 1e-6),
                float(np.linalg.norm(ne_rhs)),
            )
        # ||W (tau0 - Ju^T lam)||² + eps ||lam||²  ->  0.5 lam' H lam + f' lam (times 2)
        JuW = Ju * self._w_tau_sq
        H = JuW @ Ju.T
        H.flat[:: nl + 1] += self.config.force_weight
        f = -JuW @ tau0
        G = np.zeros((8 * len(contacts), nl))
        for i, c in enumerate(contacts):
            R = state.frame_placement(c).rotation
            G[8 * i : 8 * i + 4, 6 * i : 6 * i + 6] = self._friction.pyramid_rows(R)
            G[8 * i + 4 : 8 * i + 8, 6 * i : 6 * i + 6] = self._cop.sole_rows(c, R)
        A = np.vstack([Jb_T, G])
        upper = np.concatenate([ne_rhs, np.zeros(G.shape[0])])
        lower = np.concatenate([ne_rhs, np.full(G.shape[0], _DAQP_LOWER_INF)])
        sense = np.zeros(A.shape[0], dtype=np.int32)
        sense[:6] = _DAQP_EQUALITY
        lam, _, flag, info = daqp.solve(H, f, A, upper, lower, sense, **_DAQP_SETTINGS)
        flag = int(flag)
        feasible = flag in _DAQP_OK
        iterations = int(info.get("iterations", 0))
        if not feasible:  # Eq. 13 as a heavily weighted cost, contact limits kept
            w = self.config.dynamics_slack_weight
            H_soft = H + w * (Jb_T.T @ Jb_T)
            f_soft = f - w * (Jb_T.T @ ne_rhs)
            lower_g = np.full(G.shape[0], _DAQP_LOWER_INF)
            lam, _, soft_flag, info = daqp.solve(
                H_soft,
                f_soft,
                G,
                np.zeros(G.shape[0]),
                lower_g,
                np.zeros(G.shape[0], dtype=np.int32),
                **_DAQP_SETTINGS,
            )
            iterations += int(info.get("iterations", 0))
            if int(soft_flag) not in _DAQP_OK:
                raise HidynError(
                    f"force QP failed (DAQP exit {flag}, relaxed exit {int(soft_flag)})"
                )
        lam = np.asarray(lam, dtype=float)
        tau = tau0 - Ju.T @ lam
        return lam, tau, flag, iterations, feasible, float(np.linalg.norm(Jb_T @ lam - ne_rhs))


def _motion_stack(robot: Robot, gains: StackGains, config: BaselineConfig) -> Stack:
    """Stage 1's tasks: rigid contacts (hard), CoM and posture PDs (weighted)."""
    stack = Stack("baseline", "inverse dynamics with contact-force optimisation (Righetti 2012)")
    stack.add(ContactConstraint(damping=gains.contact_damping), 1)
    stack.add(CoMTask(P=gains.com_P, D=gains.com_D, mode="kinematic"), 2, weight=config.com_weight)
    stack.add(
        PostureTask(
            np.asarray(robot.reference_q),
            P=gains.posture_P,
            D=gains.posture_D,
            base_P=np.r_[0.0, 0.0, 0.0, np.full(3, gains.base_orientation_P)],
            base_D=np.r_[0.0, 0.0, 0.0, np.full(3, gains.base_orientation_D)],
        ),
        2,
        weight=config.posture_weight,
    )
    return stack
