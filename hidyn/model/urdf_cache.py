"""Parses of URDF files with a free-flyer root, cached while the file is unchanged."""

from __future__ import annotations

import functools
from pathlib import Path

import pinocchio as pin

from hidyn.errors import ModelError
from hidyn.model.urdf_inertia import repair_inertias


def parse_urdf_file(path: str, repair: bool = False) -> tuple[pin.Model, str, tuple]:
    """Parse of a URDF file with a free flyer, cached while the file is unchanged; callers copy
    the model. With ``repair``, the inertias MuJoCo rejects are repaired first; returns
    (model, URDF text, the :class:`~hidyn.model.urdf_inertia.InertiaRepair` tuple)."""
    try:
        stamp = Path(path).stat().st_mtime_ns
    except OSError as e:
        raise ModelError(f"URDF file {path} cannot be read: {e}") from e
    return _parse_urdf_file_cached(path, stamp, repair)


@functools.lru_cache(maxsize=16)
def _parse_urdf_file_cached(path: str, stamp: int, repair: bool) -> tuple[pin.Model, str, tuple]:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ModelError(f"URDF file {path} cannot be read: {e}") from e
    repairs: tuple = ()
    if repair:
        try:
            text, fixes = repair_inertias(text)
        except ModelError as e:
            raise ModelError(f"URDF file {path}: {e}") from e
        repairs = tuple(fixes)
    try:
        model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    except Exception as e:  # Pinocchio raises plain ValueError/RuntimeError
        raise ModelError(f"URDF file {path} is malformed: {e}") from e
    if model.njoints < 3:
        raise ModelError(f"URDF file {path} has no movable joint")
    return model, text, repairs


__all__ = ["parse_urdf_file"]
