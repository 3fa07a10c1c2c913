"""The MuJoCo plant: one robot standing on the ground, driven by joint torques.

The plant owns the MuJoCo model and data. A controller talks to it only through
:meth:`Plant.step` (desired joint torques in) and :mod:`hidyn.sim.sensors` (readings out); the
true-state accessors (:meth:`Plant.true_q`, :meth:`Plant.com`, :meth:`Plant.foot_wrench`, ...)
are for metrics and tests.

Physics runs at ``control_dt / substeps``; every physics step the actuator model turns the
(possibly delayed) desired torque into the applied torque.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import mujoco
import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, InputShapeError, NonFiniteInputError, SimulationError
from hidyn.sim import kernels
from hidyn.sim.actuators import ActuatorConfig, TorqueLog, make_actuator
from hidyn.sim.state_mapping import StateMapping
from hidyn.sim.urdf_to_mjcf import FLOOR_GEOM, IMU_SITE, urdf_to_spec

#: Name of the body of the movable platform.
PLATFORM_BODY = "platform"
#: The platform's joints in order (axis, kind): its pose is T(x, y, z) Rz Ry Rx.
PLATFORM_JOINTS = ((0, "slide"), (1, "slide"), (2, "slide"), (2, "hinge"), (1, "hinge"),
                   (0, "hinge"))
#: [kg, kg m^2] armature of the platform's joints
PLATFORM_ARMATURE = 1.0e7
_PYRAMIDAL = int(mujoco.mjtCone.mjCONE_PYRAMIDAL)


@dataclass(frozen=True)
class ModelErrorConfig:
    """Differences between the plant and the controller's (CAD) model, Sect. III-C.

    Attributes:
        mass_scale: Factor on every body's mass and inertia [-].
        base_added_mass: Mass added to the root body (hoses, electronics) [kg]; its inertia is
            scaled with it.
        base_com_offset: Shift of the root body's centre of mass [m], root frame.
        joint_damping: Viscous friction on every actuated joint [N m s/rad].
        joint_friction: Dry (Coulomb) friction on every actuated joint [N m].
    """

    mass_scale: float = 1.0
    base_added_mass: float = 0.0
    base_com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    joint_damping: float = 0.0
    joint_friction: float = 0.0

    def __post_init__(self) -> None:
        if self.mass_scale <= 0:
            raise ConfigurationError(f"mass_scale must be > 0, got {self.mass_scale}")
        if self.joint_damping < 0 or self.joint_friction < 0:
            raise ConfigurationError("joint_damping and joint_friction must be >= 0")


@dataclass(frozen=True)
class Block:
    """A static box on the ground (e.g. under one foot).

    Attributes:
        center: (x, y) of the box centre in the world [m].
        size: (length, width) of the box [m].
        height: Height of its top face above z = 0 [m].
    """

    center: tuple[float, float]
    size: tuple[float, float]
    height: float


@dataclass(frozen=True)
class GroundConfig:
    """What the feet stand on.

    Attributes:
        platform: Add a body ``platform`` carrying a box whose top face is at its origin, on
            six driven joints (slides x, y, z, then hinges z, y, x: roll-pitch-yaw about its
            origin); move or tilt it with :meth:`Plant.set_ground_pose`, which sets the joints'
            positions and velocities, so that friction carries the feet with it. The floor is
            then lowered by ``floor_drop``.
        platform_size: (length, width, thickness) of the platform box [m].
        floor_drop: How far the floor is below z = 0 when the platform is present [m].
        blocks: Static boxes on the floor.
        friction: Sliding friction of floor, platform and blocks [-].
        friction_cone: MuJoCo's friction cone of every contact, ``"pyramidal"`` (MuJoCo's
            default) or ``"elliptic"``.
        impratio: MuJoCo's ratio of frictional to normal constraint impedance (> 0): with an
            elliptic cone, 50 removes the creep of feet standing on a slope (the board) that
            the soft friction shows and the no-slip iterations do not.
    """

    platform: bool = False
    platform_size: tuple[float, float, float] = (1.0, 1.0, 0.05)
    floor_drop: float = 0.2
    blocks: tuple[Block, ...] = ()
    friction: float = 1.0
    friction_cone: Literal["pyramidal", "elliptic"] = "pyramidal"
    impratio: float = 1.0

    def __post_init__(self) -> None:
        if self.friction_cone not in ("pyramidal", "elliptic"):
            raise ConfigurationError(
                f"unknown friction_cone {self.friction_cone!r}; use 'pyramidal' or 'elliptic'")
        if not self.impratio > 0:
            raise ConfigurationError(f"impratio must be > 0, got {self.impratio}")


@dataclass(frozen=True)
class PlantConfig:
    """How the plant simulates the robot.

    Attributes:
        control_dt: Control period [s] (1 kHz in the paper).
        substeps: Physics steps per control period [-].
        integrator: MuJoCo integrator name (``"euler"``, ``"implicitfast"``, ``"rk4"``).
        control_delay_ticks: Control periods between a command and its application [-].
        actuator: Actuator model.
        model_error: Plant-vs-model differences.
        ground: Floor, platform, blocks.
        log_torques: Keep a :class:`TorqueLog` of desired vs applied torque.
        contact_threshold: Normal force above which a foot counts as in contact [N].
        noslip_iterations: MuJoCo's no-slip solver iterations (0 = off); a few (the experiments'
            presets use 5) remove the
            creep of feet standing on a slope that MuJoCo's soft friction otherwise shows.
    """

    control_dt: float = 0.001
    substeps: int = 1
    integrator: Literal["euler", "implicitfast", "rk4"] = "implicitfast"
    control_delay_ticks: int = 0
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    model_error: ModelErrorConfig = field(default_factory=ModelErrorConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    log_torques: bool = True
    contact_threshold: float = 5.0
    noslip_iterations: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.control_dt <= 0.001 + 1e-12:
            raise ConfigurationError(f"control_dt must be in (0, 1 ms], got {self.control_dt}")
        if self.substeps < 1:
            raise ConfigurationError(f"substeps must be >= 1, got {self.substeps}")
        if self.control_delay_ticks < 0:
            raise ConfigurationError("control_delay_ticks must be >= 0")
        if self.integrator not in ("euler", "implicitfast", "rk4"):
            raise ConfigurationError(f"unknown integrator {self.integrator!r}")

    @property
    def physics_dt(self) -> float:
        """Physics time step [s]."""
        return self.control_dt / self.substeps


@dataclass(frozen=True)
class Push:
    """An external force on a body over a time interval.

    Attributes:
        body: MuJoCo body name.
        force: Force in the world frame [N].
        point: Application point in the body frame [m].
        start_step: First physics step (inclusive) the force acts.
        stop_step: Last physics step (exclusive).
    """

    body: str
    force: np.ndarray
    point: np.ndarray
    start_step: int
    stop_step: int


def _check_vector(name: str, x: Any, size: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (size,):
        raise InputShapeError(f"{name} has shape {x.shape}, expected ({size},)")
    if not np.all(np.isfinite(x)):
        raise NonFiniteInputError(f"{name} holds non-finite values: {x}")
    return x


def _robot_spec(robot: Any, friction: float) -> mujoco.MjSpec:
    """The MuJoCo spec of a :class:`hidyn.model.robots.Robot` (MJCF or URDF source)."""
    mjcf = getattr(robot, "mjcf_xml", None)
    if mjcf is not None:
        try:
            return mujoco.MjSpec.from_string(mjcf)
        except Exception as e:
            raise SimulationError(f"MuJoCo could not parse the robot's MJCF: {e}") from e
    source = getattr(robot, "source", {}) or {}
    urdf = getattr(robot, "urdf_xml", None)
    if urdf is None and "model_path" in source:
        with open(source["model_path"], encoding="utf-8") as f:
            urdf = f.read()
    if urdf is None:
        raise ConfigurationError("robot has neither mjcf_xml nor a URDF source")
    soles = list(robot.contacts)
    imu_frame = getattr(robot, "imu_frame", None)
    model = robot.model
    if imu_frame is not None and (
        not model.existFrame(imu_frame)
        or model.frames[model.getFrameId(imu_frame)].parentJoint != 1
    ):
        imu_frame = None  # not on the pelvis (e.g. Talos' torso IMU): use the pelvis origin
    return urdf_to_spec(
        urdf,
        robot.model,
        soles,
        list(robot.actuated_joint_names),
        list(np.asarray(robot.torque_limits, dtype=float)),
        source.get("locked_joints", {}),
        friction,
        imu_frame=imu_frame,
        inertia_fix=source.get("inertia_fix", "none"),
        robot_name=str(getattr(robot, "name", "robot")),
    )


def _welded_bodies(root: Any) -> list[tuple[Any, np.ndarray]]:
    """The root body and its descendants attached without joints, each with its orientation in
    the root frame (root first)."""
    bodies, frontier = [], [(root, np.eye(3))]
    while frontier:
        body, rotation = frontier.pop()
        bodies.append((body, rotation))
        for child in body.bodies:
            if not child.joints:
                quat = np.asarray(child.quat, dtype=float)
                local = np.zeros(9)
                mujoco.mju_quat2Mat(local, quat / np.linalg.norm(quat))
                frontier.append((child, rotation @ local.reshape(3, 3)))
    return bodies


class Plant:
    """MuJoCo simulation of one floating-base robot driven by joint torques.

    Args:
        spec: Robot spec with a free root joint, one joint motor per actuated joint, colliding
            sole geoms on the bodies of the sole sites and a floor (see
            :func:`hidyn.sim.urdf_to_mjcf.add_plant_elements`). Modified (ground, model error).
        pin_model: Pinocchio model of the robot (free flyer), for the state conventions.
        actuated_joint_names: Order of the torque vector.
        torque_limits: Torque limit per actuated joint [N m].
        sole_frames: Names of the sole sites (= Pinocchio frames).
        config: Simulation options.

    Raises:
        SimulationError: The spec does not compile or lacks a required element.
    """

    #: Reuse the last forward pass's position and velocity stages in the first physics step of
    #: a tick (``mj_step2``); False runs plain ``mj_step`` (tests compare the two).
    _reuse_stages = True
    #: Integrators whose ``mj_step`` is ``mj_step1`` + ``mj_step2`` (RK4's is not).
    _STEP2_INTEGRATORS = (int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST),
                          int(mujoco.mjtIntegrator.mjINT_EULER))

    def __init__(
        self,
        spec: mujoco.MjSpec,
        pin_model: pin.Model,
        actuated_joint_names: Sequence[str],
        torque_limits: Sequence[float],
        sole_frames: Sequence[str],
        config: PlantConfig | None = None,
    ) -> None:
        self.config = config or PlantConfig()
        self._add_ground(spec)
        self._apply_model_error(spec, actuated_joint_names)
        spec.option.timestep = self.config.physics_dt
        spec.option.noslip_iterations = self.config.noslip_iterations
        spec.option.cone = (mujoco.mjtCone.mjCONE_ELLIPTIC
                            if self.config.ground.friction_cone == "elliptic"
                            else mujoco.mjtCone.mjCONE_PYRAMIDAL)
        spec.option.impratio = self.config.ground.impratio
        spec.option.integrator = {
            "euler": mujoco.mjtIntegrator.mjINT_EULER,
            "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
            "rk4": mujoco.mjtIntegrator.mjINT_RK4,
        }[self.config.integrator]
        try:
            self.model: mujoco.MjModel = spec.compile()
        except Exception as e:
            raise SimulationError(f"the plant model does not compile: {e}") from e
        self.spec = spec
        self.data = mujoco.MjData(self.model)
        self.pin_model = pin_model
        self.mapping = StateMapping(self.model, pin_model, actuated_joint_names)
        self._platform_q = self._platform_v = None
        self._platform_body = -1
        self._platform_velocity = np.zeros(6)
        if self.config.ground.platform:
            joints = [self.model.joint(f"{PLATFORM_BODY}_{kind}_{'xyz'[axis]}").id
                      for axis, kind in PLATFORM_JOINTS]
            self._platform_q = self.model.jnt_qposadr[joints].copy()
            self._platform_v = self.model.jnt_dofadr[joints].copy()
            self._platform_body = int(self.model.body(PLATFORM_BODY).id)
            # the joints' inertia (armature + the body's mass or inertia about the axis; the
            # body's centre of mass is at its origin)
            body_inertia = np.r_[np.full(3, self.model.body_mass[self._platform_body]),
                                 self.model.body_inertia[self._platform_body][::-1]]
            self._platform_inertia = self.model.dof_armature[self._platform_v] + body_inertia
        self.torque_limits = np.asarray(torque_limits, dtype=float)
        if self.torque_limits.shape != (len(self.mapping.actuated_joint_names),):
            raise ConfigurationError("one torque limit per actuated joint is required")
        self.sole_frames = tuple(sole_frames)
        self._sole_site = {}
        self._foot_geoms: dict[str, set[int]] = {}
        for frame in self.sole_frames:
            site_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, frame)
            if site_id < 0:
                raise SimulationError(f"the plant has no site {frame!r} for the sole frame")
            self._sole_site[frame] = site_id
            body = self.model.site_bodyid[site_id]
            geoms = {
                g
                for g in range(self.model.ngeom)
                if self.model.geom_bodyid[g] == body
                and (self.model.geom_contype[g] or self.model.geom_conaffinity[g])
            }
            if not geoms:
                raise SimulationError(f"the body of sole {frame!r} has no colliding geom")
            self._foot_geoms[frame] = geoms
        self.root_body = int(self.model.jnt_bodyid[0])
        self.imu_site = self._find_imu_site()
        self._actuator = make_actuator(self.config.actuator, self.torque_limits)
        self.torque_log = TorqueLog(self.mapping.actuated_joint_names)
        self._pushes: list[Push] = []
        self._commands: deque[np.ndarray] = deque()
        self._step_count = 0
        self._slip = np.zeros(len(self.sole_frames))
        self._last_applied = np.zeros(len(self.torque_limits))
        self._init_tick_tables()
        self.reset(pin.neutral(pin_model))

    @classmethod
    def from_robot(cls, robot: Any, config: PlantConfig | None = None) -> Plant:
        """Build the plant of a :class:`hidyn.model.robots.Robot`.

        Uses ``robot.mjcf_xml`` when present, else converts ``robot.urdf_xml`` (or the file
        ``robot.source["model_path"]``) with ``robot.source["locked_joints"]`` welded.
        """
        config = config or PlantConfig()
        # actuator kind "robot": the robot's own actuators (hydraulic Sarcos, electric URDF robots)
        config = replace(config, actuator=config.actuator.for_robot(robot))
        spec = _robot_spec(robot, config.ground.friction)
        return cls(
            spec,
            robot.model,
            list(robot.actuated_joint_names),
            list(np.asarray(robot.torque_limits, dtype=float)),
            [c.frame for c in robot.contacts],
            config,
        )

    # -- construction helpers ------------------------------------------------------------------
    def _add_ground(self, spec: mujoco.MjSpec) -> None:
        ground = self.config.ground
        friction = [ground.friction, 0.005, 0.0001]
        if ground.platform:
            for geom in spec.worldbody.geoms:
                if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
                    geom.pos = [geom.pos[0], geom.pos[1], geom.pos[2] - ground.floor_drop]
            body = spec.worldbody.add_body(name=PLATFORM_BODY, gravcomp=1.0, mass=100.0,
                                           inertia=[10.0, 10.0, 10.0], explicitinertial=True)
            # driven joints (their state is set every tick): a huge armature keeps the robot's
            # reaction from changing their velocity within a tick (< 1e-5 m/s)
            for axis, kind in PLATFORM_JOINTS:
                body.add_joint(name=f"{PLATFORM_BODY}_{kind}_{'xyz'[axis]}",
                               type=mujoco.mjtJoint.mjJNT_SLIDE if kind == "slide"
                               else mujoco.mjtJoint.mjJNT_HINGE,
                               axis=np.eye(3)[axis].tolist(), armature=PLATFORM_ARMATURE)
            length, width, thickness = ground.platform_size
            body.add_geom(
                name=PLATFORM_BODY,
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[length / 2, width / 2, thickness / 2],
                pos=[0.0, 0.0, -thickness / 2],
                contype=0,
                conaffinity=1,
                condim=6,
                friction=friction,
                rgba=[0.4, 0.5, 0.6, 1.0],
            )
        for i, block in enumerate(ground.blocks):
            if block.height <= 0:
                raise ConfigurationError(f"block {i} height must be > 0, got {block.height}")
            spec.worldbody.add_geom(
                name=f"block_{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[block.size[0] / 2, block.size[1] / 2, block.height / 2],
                pos=[block.center[0], block.center[1], block.height / 2],
                contype=0,
                conaffinity=1,
                condim=6,
                friction=friction,
                rgba=[0.5, 0.4, 0.3, 1.0],
            )

    def _apply_model_error(self, spec: mujoco.MjSpec, actuated: Sequence[str]) -> None:
        error = self.config.model_error
        root = spec.worldbody.first_body()
        for body in spec.bodies if error.mass_scale != 1.0 else []:
            if body.name == "world" or body.name == PLATFORM_BODY:
                continue
            body.mass = body.mass * error.mass_scale
            body.inertia = np.asarray(body.inertia) * error.mass_scale
            body.fullinertia = np.asarray(body.fullinertia) * error.mass_scale
        # the base is the root body; a URDF's massless root link carries its mass in the bodies
        # welded to it (as in Pinocchio's root inertia): then those take the added mass
        base = [] if root is None else [(root, np.eye(3))]
        if root is not None and root.mass <= 0:
            base = [(b, r) for b, r in _welded_bodies(root) if b.mass > 0]
        if (error.base_added_mass or any(error.base_com_offset)) and not base:
            raise ConfigurationError(
                f"cannot add mass to the base: the root body {getattr(root, 'name', None)!r} and "
                "the bodies welded to it have no mass"
            )
        if error.base_added_mass:
            scale = 1.0 + error.base_added_mass / sum(b.mass for b, _ in base)
            for body, _ in base:
                body.mass = body.mass * scale
                body.inertia = np.asarray(body.inertia) * scale
                body.fullinertia = np.asarray(body.fullinertia) * scale
        if any(error.base_com_offset):
            for body, rotation in base:  # each CoM shifted by the offset (root frame)
                body.ipos = np.asarray(body.ipos) + rotation.T @ np.asarray(error.base_com_offset)
        for name in actuated:
            joint = spec.joint(name)
            if joint is None:
                raise ConfigurationError(f"actuated joint {name!r} is not in the MuJoCo model")
            joint.damping = [error.joint_damping, 0.0, 0.0]
            joint.frictionloss = error.joint_friction

    def _find_imu_site(self) -> int:
        site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, IMU_SITE)
        if site >= 0:
            return int(site)
        for i in range(self.model.nsite):
            if "imu" in self.model.site(i).name.lower():
                return i
        raise SimulationError(f"the plant has no IMU site (named {IMU_SITE!r} or containing 'imu')")

    # -- simulation ----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return float(self.data.time)

    @property
    def tick(self) -> int:
        """Number of control periods since the last reset."""
        return self._step_count // self.config.substeps

    @property
    def n_actuated(self) -> int:
        """Number of actuated joints."""
        return len(self.torque_limits)

    def reset(
        self, q: np.ndarray, v: np.ndarray | None = None, tau: np.ndarray | None = None
    ) -> None:
        """Put the robot in state (q, v), Pinocchio convention, at time 0.

        Args:
            q: Configuration (nq,) [m, -, rad].
            v: Velocity (nv,) [m/s, rad/s]; zero by default.
            tau: Torque the actuators (and the delay line) start with [N m]; zero by default.
        """
        q = _check_vector("q", q, self.mapping.nq)
        v = np.zeros(self.mapping.nv) if v is None else _check_vector("v", v, self.mapping.nv)
        tau = (
            np.zeros(self.n_actuated) if tau is None else _check_vector("tau", tau, self.n_actuated)
        )
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.mapping.pin_to_mj_q(q)
        self.data.qvel[:] = self.mapping.pin_to_mj_v(q, v)
        self._actuator.reset(tau)
        self._commands = deque([tau.copy()] * self.config.control_delay_ticks)
        self._pushes = []
        self._step_count = 0
        self._slip = np.zeros(len(self.sole_frames))
        self._last_applied = np.clip(tau, -self.torque_limits, self.torque_limits)
        self.torque_log = TorqueLog(self.mapping.actuated_joint_names)
        self._refresh()

    def _refresh(self) -> None:
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_rnePostConstraint(self.model, self.data)
        self._refresh_count += 1  # invalidates the cached foot wrenches
        self._forwarded = self._stage_inputs()

    def _init_tick_tables(self) -> None:
        """Index tables and buffers of the per-tick functions, built once; loads the kernels."""
        kernels.warm_up()
        model = self.model
        #: foot k (sole_frames order) x geom -> the geom is one of that foot's colliding geoms
        self._foot_member = np.zeros((len(self.sole_frames), model.ngeom), dtype=np.bool_)
        for k, frame in enumerate(self.sole_frames):
            self._foot_member[k, sorted(self._foot_geoms[frame])] = True
        self._sole_index = {frame: k for k, frame in enumerate(self.sole_frames)}
        self._sole_sites = np.array([self._sole_site[f] for f in self.sole_frames], dtype=np.int64)
        self._contact_force = np.zeros((0, 6))
        self._wrench_world = np.zeros((len(self.sole_frames), 6))
        self._wrench_local = np.zeros((len(self.sole_frames), 6))
        self._wrench_key: tuple[int, bytes] | None = None
        self._refresh_count = 0
        self._forwarded: tuple[bytes, ...] | None = None
        self._site_velocity = np.zeros(6)
        self._body_id: dict[str, int] = {}
        self._tau_dof_index = self.mapping.tau_dof_index
        self._ctrl_index = np.ascontiguousarray(self.mapping.ctrl_index, dtype=np.int64)
        self._ctrl_covers_all = len(np.unique(self._ctrl_index)) == model.nu
        self.torque_limits = np.ascontiguousarray(self.torque_limits, dtype=float)
        self._applied_step = np.zeros(len(self.torque_limits))  # one physics step, clipped
        self._applied_total = np.zeros(len(self.torque_limits))  # summed over the period
        self._touching = np.zeros(len(self.sole_frames), dtype=np.bool_)
        self._site_body = np.ascontiguousarray(model.site_bodyid, dtype=np.int64)
        self._body_root = np.ascontiguousarray(model.body_rootid, dtype=np.int64)

    def _stage_inputs(self) -> tuple[bytes, ...]:
        """What MuJoCo's position and velocity stages read from mjData (the model aside)."""
        d = self.data
        return (d.qpos.tobytes(), d.qvel.tobytes(), d.mocap_pos.tobytes(),
                d.mocap_quat.tobytes(), d.eq_active.tobytes())

    def _physics_step(self, first: bool) -> None:
        """One ``mj_step``.

        The first of a control period reuses the position and velocity stages of the forward
        pass :meth:`_refresh` ran on this very state (``mj_step2``, as after ``mj_step1``: only
        ctrl and the applied forces changed since), which gives the same result as ``mj_step``
        to the last bit. It checks that qpos, qvel, the mocap poses and the active equalities
        are those of that pass; edits of the *model* between two ticks (say
        ``model.opt.gravity``) are not checked: they act from the next full pass, one physics
        step later (set ``_reuse_stages = False`` to always run ``mj_step``).
        """
        m, d = self.model, self.data
        if (
            first
            and self._reuse_stages
            and self._forwarded is not None
            and m.opt.integrator in self._STEP2_INTEGRATORS
            and mujoco.get_mjcb_control() is None
        ):
            mujoco.mj_checkPos(m, d)  # mj_step's checks (they reset a bad state)
            mujoco.mj_checkVel(m, d)
            if self._stage_inputs() == self._forwarded:
                self._forwarded = None
                mujoco.mj_step2(m, d)
                return
        self._forwarded = None
        mujoco.mj_step(m, d)

    def step(self, tau: np.ndarray) -> np.ndarray:
        """Apply desired joint torques for one control period.

        Args:
            tau: Desired torque per actuated joint [N m], ``actuated_joint_names`` order.

        Returns:
            The torque actually applied, averaged over the period [N m].

        Raises:
            InputShapeError: ``tau`` has the wrong shape.
            NonFiniteInputError: ``tau`` holds NaN or inf.
            SimulationError: The simulation diverged (non-finite state).
        """
        n = len(self.torque_limits)
        command_in = np.asarray(tau, dtype=float)
        # a finite x . x means finite entries (beyond 1e154 the detailed check decides)
        if command_in.shape != (n,) or not math.isfinite(command_in.dot(command_in)):
            command_in = _check_vector("tau", tau, n)  # raises with the reason
        self._commands.append(command_in.copy())
        command = self._commands.popleft()
        substeps = self.config.substeps
        dt = self.config.physics_dt
        data = self.data
        qvel = data.qvel
        ctrl = data.ctrl
        total, clipped = self._applied_total, self._applied_step
        total[:] = 0.0
        update = self._actuator.update
        # the actuator, the clipping, ctrl and the period's sum in one compiled pass, if the
        # actuator has one (the hydraulic one); else the actuator, then one pass for the rest
        fused = getattr(self._actuator, "update_to_ctrl", None) if self._ctrl_covers_all else None
        for k in range(substeps):
            if fused is not None:
                fused(command, qvel, self._tau_dof_index, dt, self.torque_limits, ctrl,
                      self._ctrl_index, clipped, total)
            else:
                applied = np.ascontiguousarray(update(command, qvel[self._tau_dof_index], dt),
                                               dtype=float)
                if not self._ctrl_covers_all:
                    ctrl[:] = 0.0
                kernels.clip_to_ctrl(applied, self.torque_limits, ctrl, self._ctrl_index,
                                     clipped, total)
            self._apply_pushes()
            self._physics_step(k == 0)
            self._step_count += 1
            self._accumulate_slip(dt)
        self._refresh()
        qpos = data.qpos
        if not math.isfinite(qpos.dot(qpos) + qvel.dot(qvel)) and not (
                np.isfinite(qpos).all() and np.isfinite(qvel).all()):
            raise SimulationError(f"simulation diverged at t = {self.time:.4f} s")
        self._last_applied = total / substeps
        if self.config.log_torques:
            self.torque_log.append(float(data.time), command_in, self._last_applied)
        return self._last_applied.copy()

    def last_queued_command(self) -> np.ndarray:
        """A copy of the command queued last in the control-delay line [N m] (the one applied
        ``control_delay_ticks`` steps from now).

        Raises:
            SimulationError: the plant has no delay line (``control_delay_ticks`` 0).
        """
        if not self._commands:
            raise SimulationError("the plant has no control delay: no command is queued")
        return self._commands[-1].copy()

    def amend_last_command(self, tau: np.ndarray) -> None:
        """Replace the command queued last in the control-delay line by ``tau`` [N m] (in
        place, unchecked; the torque log's last desired row too): a loop that steps the plant
        before this tick's command is ready queues a placeholder and fills it in here, before
        the step that applies it.

        Raises:
            SimulationError: the plant has no delay line (``control_delay_ticks`` 0).
        """
        if not self._commands:
            raise SimulationError("the plant has no control delay: no command is queued")
        self._commands[-1][:] = tau
        if self.config.log_torques:
            self.torque_log.amend_desired(tau)

    @property
    def last_applied_torque(self) -> np.ndarray:
        """Torque applied over the last control period [N m] (the 'load cell' value)."""
        return self._last_applied.copy()

    # -- disturbances --------------------------------------------------------------------------
    def body_names(self) -> list[str]:
        """Names of all MuJoCo bodies."""
        return [self.model.body(i).name for i in range(self.model.nbody)]

    def apply_push(
        self,
        body: str,
        force_world: Sequence[float],
        point: Sequence[float] = (0.0, 0.0, 0.0),
        start: float | None = None,
        duration: float = 0.1,
    ) -> Push:
        """Schedule an external force on a body.

        Args:
            body: MuJoCo body name (links are named as in the URDF/Pinocchio model).
            force_world: Force in the world frame [N].
            point: Application point in the body frame [m].
            start: Start time [s]; now by default.
            duration: Duration [s], rounded to whole physics steps.

        Returns:
            The scheduled push.

        Raises:
            ConfigurationError: Unknown body or negative duration.
        """
        if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body) < 0:
            raise ConfigurationError(f"unknown body {body!r}; bodies are {self.body_names()}")
        if duration < 0:
            raise ConfigurationError(f"duration must be >= 0, got {duration}")
        dt = self.config.physics_dt
        start_step = self._step_count if start is None else round(start / dt)
        push = Push(
            body,
            _check_vector("force_world", force_world, 3).copy(),
            _check_vector("point", point, 3).copy(),
            start_step,
            start_step + round(duration / dt),
        )
        self._pushes.append(push)
        return push

    def _apply_pushes(self) -> None:
        self.data.xfrc_applied[:] = 0.0
        step = self._step_count
        for push in self._pushes:
            if push.start_step <= step < push.stop_step:
                body = self._body_id.get(push.body)
                if body is None:
                    body = self._body_id[push.body] = self.model.body(push.body).id
                point = self.data.xpos[body] + self.data.xmat[body].reshape(3, 3) @ push.point
                self.data.xfrc_applied[body, :3] += push.force
                self.data.xfrc_applied[body, 3:] += kernels.cross3(
                    point - self.data.xipos[body], push.force
                )

    def push_force(self) -> np.ndarray:
        """Sum of the external push forces acting during the last physics step [N], world."""
        step = self._step_count - 1
        force = np.zeros(3)
        for push in self._pushes:
            if push.start_step <= step < push.stop_step:
                force += push.force
        return force

    def set_ground_pose(self, pos: Sequence[float], rpy: Sequence[float],
                        velocity: Sequence[float] | None = None,
                        rpy_rate: Sequence[float] | None = None,
                        acceleration: Sequence[float] | None = None,
                        rpy_acceleration: Sequence[float] | None = None) -> None:
        """Drive the platform: top-face centre position [m] and roll-pitch-yaw [rad], with
        their rates [m/s], [rad/s] and second derivatives [m/s^2], [rad/s^2] (None: zero).

        Sets the platform's joint positions and velocities, and the joint forces that give it
        the acceleration until the next call: the contact solver then accelerates the feet
        with it in the same step (friction carries them; a velocity set tick by tick alone is
        followed only with the contact's time constant).

        Raises:
            ConfigurationError: The plant was built without a platform.
        """
        if self._platform_q is None:
            raise ConfigurationError("the plant has no platform; use GroundConfig(platform=True)")
        pose = np.r_[_check_vector("pos", pos, 3), _check_vector("rpy", rpy, 3)[::-1]]
        rates, accelerations = np.zeros(6), np.zeros(6)
        if velocity is not None:
            rates[:3] = _check_vector("velocity", velocity, 3)
        if rpy_rate is not None:
            rates[3:] = _check_vector("rpy_rate", rpy_rate, 3)[::-1]
        if acceleration is not None:
            accelerations[:3] = _check_vector("acceleration", acceleration, 3)
        if rpy_acceleration is not None:
            accelerations[3:] = _check_vector("rpy_acceleration", rpy_acceleration, 3)[::-1]
        self.data.qpos[self._platform_q] = pose
        self.data.qvel[self._platform_v] = rates
        self.data.qfrc_applied[self._platform_v] = self._platform_inertia * accelerations

    def ground_velocity_at(self, point: np.ndarray) -> np.ndarray:
        """World linear velocity [m/s] of the platform at a world point (zero without one)."""
        if self._platform_q is None:
            return np.zeros(3)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY,
                                 self._platform_body, self._platform_velocity, 0)
        w, v = self._platform_velocity[:3], self._platform_velocity[3:]
        return v + np.cross(w, np.asarray(point) - self.data.xpos[self._platform_body])

    # -- true state (metrics only) -------------------------------------------------------------
    def true_q(self) -> np.ndarray:
        """True configuration, Pinocchio convention (metrics only)."""
        return self.mapping.mj_to_pin_q(self.data.qpos)

    def true_v(self) -> np.ndarray:
        """True velocity, Pinocchio convention (metrics only)."""
        return self.mapping.mj_to_pin_v(self.data.qpos, self.data.qvel)

    def true_base_acceleration(self) -> np.ndarray:
        """True base origin linear acceleration in the world frame [m/s^2] (metrics only)."""
        acc = np.zeros(6)
        mujoco.mj_objectAcceleration(
            self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, self.root_body, acc, 0
        )
        return acc[3:] + self.model.opt.gravity

    def total_mass(self) -> float:
        """Mass of the robot [kg]."""
        return float(self.model.body_subtreemass[self.root_body])

    def com(self) -> np.ndarray:
        """Centre of mass of the robot in the world [m]."""
        return self.data.subtree_com[self.root_body].copy()

    def com_velocity(self) -> np.ndarray:
        """Centre-of-mass velocity in the world [m/s]."""
        mujoco.mj_subtreeVel(self.model, self.data)
        return self.data.subtree_linvel[self.root_body].copy()

    def linear_momentum(self) -> np.ndarray:
        """Linear momentum of the robot in the world [kg m/s]."""
        return self.total_mass() * self.com_velocity()

    def sole_pose(self, frame: str) -> pin.SE3:
        """World placement of a sole site (oMf style)."""
        site = self._site(frame)
        d = self.data
        return pin.SE3(d.site_xmat[site].reshape(3, 3), d.site_xpos[site])  # SE3 copies them

    def sole_sites(self, frames: Sequence[str]) -> np.ndarray:
        """MuJoCo site ids of sole frames (for :meth:`rest_quantities`)."""
        return np.array([self._site(f) for f in frames], dtype=np.int64)

    def rest_quantities(self, sites: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The true pelvis and soles as a rest judgement reads them, in one compiled pass
        (:func:`hidyn.sim.kernels.rest_quantities`): ``out[0]`` the pelvis's R[2, 2] (the
        cosine of its tilt), ``out[1]`` its squared angular speed [rad^2/s^2], then per sole
        site (:meth:`sole_sites`) its R[2, 2] and its height [m]; ``out`` has
        ``2 + 2 len(sites)`` entries. Returns ``out``."""
        d = self.data
        kernels.rest_quantities(d.qpos, d.qvel, d.site_xmat, d.site_xpos, sites, out)
        return out

    def _site(self, frame: str) -> int:
        if frame not in self._sole_site:
            raise ConfigurationError(f"unknown sole {frame!r}; soles are {list(self.sole_frames)}")
        return self._sole_site[frame]

    def foot_wrench(self, frame: str, local: bool = False) -> np.ndarray:
        """Contact wrench of the ground on one foot, about the sole frame origin.

        Args:
            frame: Sole frame name.
            local: Express it in the sole frame instead of the world axes.

        Returns:
            (force [N], torque [N m]), shape (6,).
        """
        self._site(frame)  # a clear error for an unknown sole
        world, sole = self._contact_wrenches()
        return (sole if local else world)[self._sole_index[frame]].copy()

    def foot_wrenches(self, local: bool = False) -> dict[str, np.ndarray]:
        """:meth:`foot_wrench` for every sole."""
        world, sole = self._contact_wrenches()
        wrenches = sole if local else world
        return {f: wrenches[k].copy() for k, f in enumerate(self.sole_frames)}

    def sole_wrench_array(self, local: bool = False) -> np.ndarray:
        """:meth:`foot_wrench` of every sole as one ``(len(sole_frames), 6)`` array (a copy)."""
        world, sole = self._contact_wrenches()
        return (sole if local else world).copy()

    def sole_positions(self) -> np.ndarray:
        """World positions of the sole sites [m], ``(len(sole_frames), 3)`` (a copy); row k is
        ``sole_pose(sole_frames[k]).translation``."""
        return self.data.site_xpos[self._sole_sites]

    def sole_positions_at(self, qpos: np.ndarray) -> np.ndarray:
        """World positions of the sole sites [m] at each row of ``qpos`` ((T, nq), MuJoCo's
        order, as a loop log's ``plant_qpos``): ``(T, len(sole_frames), 3)``. The plant's own
        state is untouched (:meth:`sole_placements_at`)."""
        return self.sole_placements_at(qpos)[0]

    def sole_placements_at(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions [m] ``(T, len(sole_frames), 3)`` and rotations ``(T,
        len(sole_frames), 3, 3)`` of the sole sites at each row of ``qpos`` ((T, nq),
        MuJoCo's order); a scratch ``MjData`` runs the kinematics, the plant's own state is
        untouched.

        Raises:
            InputShapeError: ``qpos`` rows of the wrong width.
        """
        qpos = np.atleast_2d(np.asarray(qpos, dtype=float))
        if qpos.shape[1] != self.model.nq:
            raise InputShapeError(f"sole_placements_at: qpos has shape {qpos.shape}, expected "
                                  f"(T, {self.model.nq})")
        scratch = mujoco.MjData(self.model)
        ns = len(self._sole_sites)
        positions = np.empty((qpos.shape[0], ns, 3))
        rotations = np.empty((qpos.shape[0], ns, 3, 3))
        for k, q in enumerate(qpos):
            scratch.qpos[:] = q
            mujoco.mj_kinematics(self.model, scratch)
            positions[k] = scratch.site_xpos[self._sole_sites]
            rotations[k] = scratch.site_xmat[self._sole_sites].reshape(ns, 3, 3)
        return positions, rotations

    def _contact_wrenches(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sole's wrench, (nsoles, 6) in world and in sole axes (views of the cache).

        One pass over the contacts: their contact-frame forces (MuJoCo's ``mj_contactForce``,
        :func:`hidyn.sim.kernels.contact_forces`), then
        :func:`hidyn.sim.kernels.contact_wrenches` (the per-point formula
        ``sum_c (p_c - o) x f_c + t_c`` of each foot's contacts). Computed once per plant
        state: reused until the next step or reset, unless the constraint forces changed
        (someone ran MuJoCo on ``data`` directly).
        """
        m, d = self.model, self.data
        key = self._wrench_key
        efc_force = d.efc_force.tobytes()  # bit for bit: any change recomputes
        if key is not None and key[0] == self._refresh_count and key[1] == efc_force:
            return self._wrench_world, self._wrench_local
        ncon = d.ncon
        if ncon == 0:
            self._wrench_world[:] = 0.0
            self._wrench_local[:] = 0.0
        else:
            if ncon > len(self._contact_force):
                self._contact_force = np.zeros((2 * ncon, 6))
            contact = d.contact
            forces = self._contact_force[:ncon]
            # = mj_contactForce(m, d, i, forces[i]) for every contact, in one compiled pass
            kernels.contact_forces(d.efc_force, contact.efc_address, contact.friction,
                                   contact.dim, int(m.opt.cone) == _PYRAMIDAL, forces)
            kernels.contact_wrenches(
                contact.geom,  # strided views of MuJoCo's contact structs, no copies
                self._foot_member,
                contact.frame,
                contact.pos,
                forces,
                self._sole_sites,
                d.site_xpos,
                d.site_xmat,
                self._wrench_world,
                self._wrench_local,
            )
        self._wrench_key = (self._refresh_count, efc_force)
        return self._wrench_world, self._wrench_local

    def center_of_pressure(self, frame: str) -> np.ndarray | None:
        """Centre of pressure of one foot in its sole frame (x, y) [m]; None without contact."""
        wrench = self.foot_wrench(frame, local=True)
        if wrench[2] < self.config.contact_threshold:
            return None
        return np.array([-wrench[4] / wrench[2], wrench[3] / wrench[2]])

    def in_contact(self, frame: str) -> bool:
        """Whether the foot's normal force exceeds ``contact_threshold``."""
        return bool(self.foot_wrench(frame, local=True)[2] > self.config.contact_threshold)

    def _accumulate_slip(self, dt: float) -> None:
        d = self.data
        if d.ncon == 0:
            return
        if self._platform_q is None:  # one compiled pass (kernels.accumulate_slip)
            kernels.accumulate_slip(d.contact.geom, self._foot_member, self._touching, d.cvel,
                                    d.site_xpos, d.subtree_com, self._sole_sites,
                                    self._site_body, self._body_root, float(dt), self._slip)
            return
        touching = self._touching
        kernels.touching_feet(d.contact.geom, self._foot_member, touching)  # a strided view
        velocity = self._site_velocity
        for k, frame in enumerate(self.sole_frames):
            if touching[k]:
                mujoco.mj_objectVelocity(
                    self.model, d, mujoco.mjtObj.mjOBJ_SITE, self._sole_site[frame], velocity, 0
                )
                # relative to the ground under the foot
                horizontal = velocity[3:5] - self.ground_velocity_at(
                    d.site_xpos[self._sole_site[frame]])[:2]
                # = np.linalg.norm(horizontal), which is sqrt(x . x)
                self._slip[k] += math.sqrt(horizontal.dot(horizontal)) * dt

    def foot_slip(self) -> dict[str, float]:
        """Horizontal distance each sole travelled while touching the ground since reset [m]."""
        return {f: float(self._slip[k]) for k, f in enumerate(self.sole_frames)}

    def contact_pairs(self) -> list[tuple[str, str]]:
        """Names of the geom pairs in contact now."""
        return [
            (self.model.geom(c.geom1).name, self.model.geom(c.geom2).name)
            for c in self.data.contact[: self.data.ncon]
        ]

    def imu_pose(self) -> pin.SE3:
        """World placement of the IMU site."""
        return pin.SE3(
            self.data.site_xmat[self.imu_site].reshape(3, 3).copy(),
            self.data.site_xpos[self.imu_site].copy(),
        )

    def imu_in_base(self) -> pin.SE3:
        """Placement of the IMU site in the root body frame (constant: the site is welded).

        Raises:
            SimulationError: The IMU site is not rigidly attached to the root body.
        """
        body = self.model.site_bodyid[self.imu_site]
        if (
            self.model.body_weldid[body] != self.model.body_weldid[self.root_body]
            and body != self.root_body
        ):
            raise SimulationError("the IMU site is not rigidly attached to the root body")
        root = pin.SE3(
            self.data.xmat[self.root_body].reshape(3, 3).copy(),
            self.data.xpos[self.root_body].copy(),
        )
        return root.inverse() * self.imu_pose()

    # -- health --------------------------------------------------------------------------------
    def warnings(self) -> list[str]:
        """MuJoCo warnings raised since the last reset, e.g. ``["mjWARN_BADQACC x3"]``."""
        return [
            f"{mujoco.mjtWarning(i).name} x{w.number}"
            for i, w in enumerate(self.data.warning)
            if w.number > 0
        ]

    def check_warnings(self) -> None:
        """Raise if MuJoCo warned since the last reset.

        Raises:
            SimulationError: With the list of warnings.
        """
        found = self.warnings()
        if found:
            raise SimulationError(f"MuJoCo warnings at t = {self.time:.4f} s: {found}")


__all__ = [
    "FLOOR_GEOM",
    "PLATFORM_BODY",
    "PLATFORM_JOINTS",
    "Block",
    "GroundConfig",
    "ModelErrorConfig",
    "Plant",
    "PlantConfig",
    "Push",
]
