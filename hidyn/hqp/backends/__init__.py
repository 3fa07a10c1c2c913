"""QP back-ends of the cascade, chosen by name and imported lazily.

Each adapter solves ``min 1/2 x'Hx + f'x  s.t.  G x <= upper`` and reports a :class:`QPResult`
with multipliers ``>= 0`` for the inequality rows. A missing optional solver raises
:class:`~hidyn.errors.BackendNotAvailableError` naming the package to install.
"""

from __future__ import annotations

import importlib

from hidyn.errors import BackendNotAvailableError, UnknownBackendError
from hidyn.hqp.backends.base import QPBackend, QPResult, QPStatus

#: name -> (module, class, pip requirement that brings it)
BACKENDS: dict[str, tuple[str, str, str]] = {
    "daqp": ("hidyn.hqp.backends.daqp_backend", "DaqpBackend", "daqp"),
    "proxqp": ("hidyn.hqp.backends.proxqp_backend", "ProxqpBackend", "proxsuite"),
    "quadprog": ("hidyn.hqp.backends.quadprog_backend", "QuadprogBackend", "quadprog  (or: pip install 'hidyn[quadprog]')"),
}


def available_backends() -> list[str]:
    """Names of the back-ends whose packages import on this machine."""
    names = []
    for name in BACKENDS:
        try:
            make_backend(name)
        except BackendNotAvailableError:
            continue
        names.append(name)
    return names


def make_backend(name: str, **settings) -> QPBackend:
    """Instantiate the back-end called ``name`` with solver ``settings``.

    Raises:
        UnknownBackendError: ``name`` is not one of :data:`BACKENDS`.
        BackendNotAvailableError: its Python package is not installed.
    """
    if isinstance(name, QPBackend):
        return name
    try:
        module_name, class_name, requirement = BACKENDS[name]
    except (KeyError, TypeError):
        raise UnknownBackendError(
            f"unknown QP back-end {name!r}; known back-ends: {', '.join(BACKENDS)}"
        ) from None
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise BackendNotAvailableError(
            f"QP back-end {name!r} needs a package that is not installed: pip install {requirement}"
        ) from e
    return getattr(module, class_name)(**settings)


__all__ = ["BACKENDS", "QPBackend", "QPResult", "QPStatus", "available_backends", "make_backend"]
