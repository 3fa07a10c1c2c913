"""Loading robots: the public entry point of :mod:`hidyn.model`.

``load_robot(name)`` returns a :class:`~hidyn.model.robot.Robot`: a Pinocchio model with a free-flyer root, the
sole contact surfaces, a standing reference posture with both soles flat on z = 0, the torque
limits, and (for generated robots) the MuJoCo plant MJCF of the same robot.

Two kinds of robots:

* generated (``sarcos-lower-body``, ``sarcos-full``): built from
  :class:`~hidyn.model.sarcos.SarcosParameters`, exported to URDF and MJCF;
* URDF robots (``talos``, ``talos-legs``, ``g1``, or any JSON file): a JSON file in
  ``hidyn/model/data/`` names the URDF (relative to example-robot-data's ``robots`` folder, to
  the JSON file's folder, or absolute), an optional SRDF posture, the contact frames (adding a
  sole frame under a given parent frame when the URDF has none), the sole sizes, posture values
  and joints to lock. See ``g1.json`` for every key. ``"inertia_fix"`` (``"none"``,
  ``"mujoco"``, ``"hidyn"``) says what to do with link inertias the simulator rejects (see
  :mod:`hidyn.model.urdf_inertia`); with ``"hidyn"`` the repairs are in
  ``robot.source["inertia_repairs"]``. ``"actuator"`` (``{"kind": "electric",
  "bandwidth_hz": 1000, "delay_steps": 1}`` or ``{"kind": "hydraulic"}``) names the robot's own
  actuators, the plant's model under real conditions (:class:`~hidyn.model.robot.ActuatorSpec`;
  default electric).
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from hidyn.errors import ConfigurationError, FrameNotFoundError, ModelError
from hidyn.model.capturability import robot_step_limits
from hidyn.model.contact_surface import ContactSurface
from hidyn.model.description import rpy_to_matrix
from hidyn.model.export_urdf import to_urdf
from hidyn.model.robot import (
    ACTUATOR_PARAMETERS,
    MJCF_OPTIONS,
    ActuatorSpec,
    Robot,
    missing_frame_message,
    plant_mjcf,
)
from hidyn.model.sarcos import SarcosParameters, reference_joint_positions, sarcos_description
from hidyn.model.urdf_cache import parse_urdf_file
from hidyn.model.urdf_inertia import INERTIA_FIX_MODES

DATA_DIR = Path(__file__).with_name("data")
GENERATED_ROBOTS = ("sarcos-lower-body", "sarcos-full")
_FLAT_TOLERANCE = 1e-9  # [rad] tilt and [m] height mismatch allowed for the reference soles


# --------------------------------------------------------------------------- public functions


def available_robots() -> list[str]:
    """Names accepted by :func:`load_robot` (generated robots and ``data/*.json``)."""
    return sorted([*GENERATED_ROBOTS, *(p.stem for p in DATA_DIR.glob("*.json"))])


def load_robot(name_or_json_path: str | Path, **overrides: Any) -> Robot:
    """Load a robot by name or from a robot JSON file.

    Args:
        name_or_json_path: One of :func:`available_robots`, or a path to a robot JSON file.
        **overrides: Generated robots: ``parameters`` (a SarcosParameters), any
            SarcosParameters field (e.g. ``mass_scale=1.1``) and the MJCF options
            ``timestep``, ``friction``, ``toe_joint``, ``integrator``. URDF robots: any
            top-level JSON key (e.g. ``reference_posture={...}``), replacing the file's value.
            Both: ``step_limits`` ({name: value}, :class:`~hidyn.model.capturability.StepLimits`;
            a JSON's ``"step_limits"`` likewise), the rest from the leg geometry.

    Returns:
        A new, independent :class:`Robot`.

    Raises:
        ModelError: Unknown robot, missing or malformed JSON/URDF/SRDF, or a reference
            posture that does not put the soles flat.
        FrameNotFoundError: A contact frame (or parent frame, or joint) not in the model.
        ConfigurationError: Unknown or invalid overrides or step limits.
    """
    key = str(name_or_json_path)
    if key in GENERATED_ROBOTS:
        return _load_generated(key, overrides)
    path = Path(key)
    if path.suffix == ".json" or path.exists():
        if not path.is_file():
            raise ModelError(f"Robot JSON file {path} does not exist")
        return _load_urdf_robot(_read_json(path), path.parent, overrides)
    json_path = DATA_DIR / f"{key}.json"
    if json_path.is_file():
        return _load_urdf_robot(_read_json(json_path), json_path.parent, overrides)
    raise ModelError(
        f"Unknown robot {key!r}; available robots: {available_robots()} "
        f"(or pass the path of a robot JSON file)"
    )


def example_robot_data_dir() -> Path:
    """The ``robots`` folder of the installed example-robot-data package.

    Raises:
        ModelError: If example-robot-data is not installed.
    """
    return _erd_robots_dir()


# --------------------------------------------------------------------------- generated robots


def _load_generated(name: str, overrides: dict[str, Any]) -> Robot:
    overrides = dict(overrides)
    mjcf_options = {k: overrides.pop(k) for k in MJCF_OPTIONS if k in overrides}
    step_limits = overrides.pop("step_limits", None)
    parameters = overrides.pop("parameters", None) or SarcosParameters()
    if not isinstance(parameters, SarcosParameters):
        raise ConfigurationError(
            f"parameters must be a SarcosParameters, got {type(parameters).__name__}"
        )
    if overrides:
        parameters = parameters.with_overrides(**overrides)
    full = name == "sarcos-full"
    description = sarcos_description(parameters, full=full)
    urdf_xml = to_urdf(description)
    model = _model_from_urdf_string(urdf_xml, name)
    armature = {j.name: j.armature for j in description.actuated_joints}
    for jid in range(2, model.njoints):
        model.armature[model.idx_vs[jid]] = armature[model.names[jid]]
    contacts = description.soles
    q_ref = _standing_configuration(
        model, reference_joint_positions(parameters, full=full), contacts, name
    )
    source = {
        "kind": "generated",
        "model_path": name,
        "package_dirs": [],
        "locked_joints": {},
        "added_frames": [],
        "parameters": {f.name: getattr(parameters, f.name) for f in fields(parameters)},
    }
    return _checked(Robot(
        name=name,
        model=model,
        contacts=contacts,
        reference_q=q_ref,
        source=source,
        urdf_xml=urdf_xml,
        mjcf_xml=plant_mjcf(description, q_ref, **mjcf_options),
        description=description,
        imu_frame=description.imu_frame,
        step_limits=step_limits,
    ))


def _model_from_urdf_string(urdf_xml: str, name: str) -> pin.Model:
    try:
        return pin.buildModelFromXML(urdf_xml, pin.JointModelFreeFlyer())
    except Exception as e:  # Pinocchio raises plain ValueError/RuntimeError
        raise ModelError(f"Generated URDF of {name!r} cannot be parsed by Pinocchio: {e}") from e


# --------------------------------------------------------------------------- URDF robots


def _read_json(path: Path) -> dict[str, Any]:
    try:
        spec = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ModelError(f"Robot JSON file {path} is not valid JSON: {e}") from e
    except OSError as e:
        raise ModelError(f"Robot JSON file {path} cannot be read: {e}") from e
    if not isinstance(spec, dict):
        raise ModelError(f"Robot JSON file {path} must hold an object, got {type(spec).__name__}")
    spec.setdefault("name", path.stem)
    spec["_json_path"] = str(path)
    return spec


def _require(spec: Mapping[str, Any], key: str, kind: type | tuple[type, ...]) -> Any:
    where = spec.get("_json_path", spec.get("name"))
    if key not in spec:
        raise ModelError(f"Robot JSON {where}: missing key {key!r}")
    if not isinstance(spec[key], kind):
        raise ModelError(
            f"Robot JSON {where}: {key!r} must be {kind}, got {type(spec[key]).__name__}"
        )
    return spec[key]


@functools.cache
def _erd_robots_dir() -> Path:
    for entry in sys.path:
        candidate = Path(entry) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate.resolve()
    raise ModelError("example-robot-data is not installed (pip install example-robot-data)")


def _resolve(relative: str, base_dir: Path, what: str, robot: str) -> Path:
    p = Path(relative)
    candidates = [p] if p.is_absolute() else [base_dir / p]
    if not p.is_absolute():
        try:
            candidates.append(_erd_robots_dir() / p)
        except ModelError:
            pass
    for c in candidates:
        if c.is_file():
            return c.resolve()
    raise ModelError(
        f"{what} file {relative!r} of robot {robot!r} does not exist "
        f"(looked at {[str(c) for c in candidates]})"
    )


def _load_urdf_robot(spec: dict[str, Any], base_dir: Path, overrides: dict[str, Any]) -> Robot:
    spec = {**spec, **overrides}
    name = str(spec.get("name"))
    urdf_path = _resolve(_require(spec, "urdf", str), base_dir, "URDF", name)
    inertia_fix = spec.get("inertia_fix", "none")
    if inertia_fix not in INERTIA_FIX_MODES:
        raise ModelError(
            f"Robot {name!r}: 'inertia_fix' must be one of {list(INERTIA_FIX_MODES)}, "
            f"got {inertia_fix!r}"
        )
    cached_model, urdf_xml, repairs = parse_urdf_file(
        str(urdf_path), repair=inertia_fix == "hidyn"
    )
    full_model = cached_model.copy()

    package_dirs = [str(Path(base_dir / d).resolve()) for d in spec.get("package_dirs", [])]
    try:
        package_dirs.append(
            str(_erd_robots_dir().parent.parent)
        )  # for package://example-robot-data/...
    except ModelError:
        pass

    joint_values: dict[str, float] = {}
    if "srdf" in spec:
        joint_values.update(
            _srdf_posture(
                full_model,
                _resolve(spec["srdf"], base_dir, "SRDF", name),
                str(spec.get("srdf_state", "half_sitting")),
                name,
            )
        )
    posture = spec.get("reference_posture", {})
    if not isinstance(posture, dict):
        raise ModelError(
            f"Robot {name!r}: 'reference_posture' must map joint names to angles [rad]"
        )
    joint_values.update({k: float(v) for k, v in posture.items()})
    q_full = _joint_configuration(full_model, joint_values, name)

    locked = _locked_joints(full_model, spec, name)
    locked_values = {j: float(q_full[full_model.idx_qs[full_model.getJointId(j)]]) for j in locked}
    if locked:
        ids = [full_model.getJointId(j) for j in locked]
        model = pin.buildReducedModel(full_model, ids, q_full)
    else:
        model = full_model

    contacts, added = _contacts(model, _require(spec, "contacts", list), name)
    kept = {j: v for j, v in joint_values.items() if j not in locked and j != "root_joint"}
    q_ref = _standing_configuration(model, kept, contacts, name)
    imu = spec.get("imu_frame")
    if imu is not None and not model.existFrame(imu):
        raise FrameNotFoundError(missing_frame_message(model, imu, f"robot {name!r} (imu_frame)"))
    source = {
        "kind": "urdf",
        "model_path": str(urdf_path),
        "package_dirs": package_dirs,
        "locked_joints": locked_values,
        "added_frames": added,
        "json_path": spec.get("_json_path"),
        "inertia_fix": inertia_fix,
        "inertia_repairs": [r.to_dict() for r in repairs],
    }
    return _checked(Robot(
        name=name,
        model=model,
        contacts=contacts,
        reference_q=q_ref,
        source=source,
        urdf_xml=urdf_xml,
        imu_frame=imu,
        actuator=_actuator(spec, name),
        step_limits=spec.get("step_limits"),
    ))


def _checked(robot: Robot) -> Robot:
    """``robot`` once the step limits it was given are valid (ConfigurationError otherwise)."""
    if robot.step_limit_values:
        robot_step_limits(robot)
    return robot


def _actuator(spec: Mapping[str, Any], robot: str) -> ActuatorSpec:
    """The JSON's ``"actuator"`` (default: electric at the default bandwidth)."""
    value = spec.get("actuator", {"kind": "electric"})
    if not isinstance(value, dict) or not isinstance(value.get("kind"), str):
        raise ModelError(
            f"Robot {robot!r}: 'actuator' must be an object with a 'kind' "
            f"({list(ACTUATOR_PARAMETERS)}) and its parameters, got {value!r}"
        )
    try:
        return ActuatorSpec(value["kind"], {k: v for k, v in value.items() if k != "kind"})
    except ConfigurationError as e:
        raise ModelError(f"Robot {robot!r}: 'actuator': {e}") from e


def _srdf_posture(model: pin.Model, srdf: Path, state: str, robot: str) -> dict[str, float]:
    scratch = model.copy()
    try:
        pin.loadReferenceConfigurations(scratch, str(srdf), False)
    except Exception as e:
        raise ModelError(f"SRDF file {srdf} of robot {robot!r} is malformed: {e}") from e
    if state not in scratch.referenceConfigurations:
        raise ModelError(
            f"SRDF file {srdf} has no group_state {state!r}; it has "
            f"{sorted(scratch.referenceConfigurations.keys())}"
        )
    q = scratch.referenceConfigurations[state]
    return {
        model.names[j]: float(q[model.idx_qs[j]])
        for j in range(2, model.njoints)
        if model.nqs[j] == 1
    }


def _joint_configuration(model: pin.Model, values: Mapping[str, float], robot: str) -> np.ndarray:
    q = pin.neutral(model)
    for joint, value in values.items():
        if joint == "root_joint":
            continue
        if not model.existJointName(joint):
            raise FrameNotFoundError(
                f"Robot {robot!r} has no joint {joint!r}; joints: {list(model.names[2:])}"
            )
        jid = model.getJointId(joint)
        if model.nqs[jid] != 1:
            raise ModelError(f"Robot {robot!r}: joint {joint!r} is not a 1-DoF joint")
        q[model.idx_qs[jid]] = value
    return q


def _locked_joints(model: pin.Model, spec: Mapping[str, Any], robot: str) -> list[str]:
    names = list(model.names[2:])
    if "keep_joints" in spec and "locked_joints" in spec:
        raise ModelError(f"Robot {robot!r}: give either 'keep_joints' or 'locked_joints', not both")
    if "keep_joints" in spec:
        keep = list(spec["keep_joints"])
        unknown = [j for j in keep if j not in names]
        if unknown:
            raise FrameNotFoundError(
                f"Robot {robot!r}: keep_joints {unknown} not in the URDF; joints: {names}"
            )
        return [j for j in names if j not in keep]
    locked = list(spec.get("locked_joints", []))
    unknown = [j for j in locked if j not in names]
    if unknown:
        raise FrameNotFoundError(
            f"Robot {robot!r}: locked_joints {unknown} not in the URDF; joints: {names}"
        )
    return locked


def _contacts(
    model: pin.Model, entries: list[Any], robot: str
) -> tuple[tuple[ContactSurface, ...], list[dict]]:
    contacts: list[ContactSurface] = []
    added: list[dict[str, Any]] = []
    for entry in entries:
        if not isinstance(entry, dict) or not {"name", "frame", "length", "width"} <= set(entry):
            raise ModelError(
                f"Robot {robot!r}: each contact needs name, frame, length, width; got {entry}"
            )
        frame = str(entry["frame"])
        if "parent_frame" in entry:
            parent = str(entry["parent_frame"])
            if not model.existFrame(parent):
                raise FrameNotFoundError(
                    missing_frame_message(
                        model, parent, f"robot {robot!r} (contact {entry['name']!r})"
                    )
                )
            if model.existFrame(frame):
                raise ModelError(
                    f"Robot {robot!r}: contact frame {frame!r} already exists; drop 'parent_frame'"
                )
            placement = pin.SE3(
                rpy_to_matrix(tuple(entry.get("rpy", (0.0, 0.0, 0.0)))),
                np.asarray(entry.get("xyz", (0.0, 0.0, 0.0)), dtype=float),
            )
            pid = model.getFrameId(parent)
            pf = model.frames[pid]
            model.addFrame(
                pin.Frame(
                    frame, pf.parentJoint, pid, pf.placement * placement, pin.FrameType.OP_FRAME
                )
            )
            added.append(
                {
                    "name": frame,
                    "parent_frame": parent,
                    "xyz": list(placement.translation),
                    "rpy": list(entry.get("rpy", (0.0, 0.0, 0.0))),
                }
            )
        elif not model.existFrame(frame):
            raise FrameNotFoundError(
                missing_frame_message(model, frame, f"robot {robot!r} (contact {entry['name']!r})")
            )
        length, width = float(entry["length"]), float(entry["width"])
        if length <= 0.0 or width <= 0.0:
            raise ModelError(
                f"Robot {robot!r}: contact {entry['name']!r} needs positive length and width"
            )
        toe = entry.get("toe_joint_from_tip")
        contacts.append(
            ContactSurface(
                str(entry["name"]), frame, length, width,
                toe_joint_from_tip=None if toe is None else float(toe),
            )
        )
    names = {c.name for c in contacts}
    if not {"left_foot", "right_foot"} <= names:
        raise ModelError(
            f"Robot {robot!r}: contacts must include 'left_foot' and 'right_foot', got {sorted(names)}"
        )
    return tuple(contacts), added


# --------------------------------------------------------------------------- shared helpers


def _standing_configuration(
    model: pin.Model,
    joint_values: Mapping[str, float],
    contacts: tuple[ContactSurface, ...],
    robot: str,
) -> np.ndarray:
    """Upright base over the midpoint of the soles, lowest sole on z = 0; checks flatness."""
    q = _joint_configuration(model, joint_values, robot)
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    outside = [
        n for n, v, a, b in zip(model.names[2:], q[7:], lo, hi) if not a - 1e-12 <= v <= b + 1e-12
    ]
    if outside:
        raise ModelError(
            f"Robot {robot!r}: reference posture violates the limits of joints {outside}"
        )
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    feet = [c for c in contacts if c.name in ("left_foot", "right_foot")]
    placements = [data.oMf[model.getFrameId(c.frame)] for c in feet]
    q[0:2] -= np.mean([p.translation[:2] for p in placements], axis=0)
    q[2] -= min(p.translation[2] for p in placements)
    heights = [p.translation[2] for p in placements]
    tilts = [float(np.arccos(np.clip(p.rotation[2, 2], -1.0, 1.0))) for p in placements]
    if max(tilts) > 1e-6 or max(heights) - min(heights) > 1e-6:
        raise ModelError(
            f"Robot {robot!r}: the reference posture does not put the soles flat on the ground "
            f"(tilts {tilts} rad, heights {heights} m); adjust 'reference_posture'"
        )
    return q


__all__ = [
    "DATA_DIR", "GENERATED_ROBOTS", "available_robots", "example_robot_data_dir", "load_robot",
]
