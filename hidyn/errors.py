"""The exception hierarchy of hidyn.

Every error hidyn raises on purpose derives from :class:`HidynError`, so a caller can catch
one root; the subclasses say which kind of thing went wrong and carry the context
(level and matrix, frame name and the valid ones, missing package and how to install it).
"""

from __future__ import annotations


class HidynError(Exception):
    """Root of every exception raised by hidyn."""


class InputShapeError(HidynError, ValueError):
    """An array has the wrong shape (the message names the owner and the expected shape)."""


class NonFiniteInputError(HidynError, ValueError):
    """An array holds NaN or inf where finite numbers are required."""


class ConfigurationError(HidynError, ValueError):
    """A parameter (gain, weight, option) is out of its valid range or of the wrong kind."""


class UnknownBackendError(HidynError, ValueError):
    """A QP back-end name that hidyn does not know."""


class BackendNotAvailableError(HidynError, ImportError):
    """A known QP back-end whose Python package is not installed."""


class SolverError(HidynError, RuntimeError):
    """A QP back-end failed in a way that leaves no usable answer."""


class ModelError(HidynError):
    """A robot description that cannot be loaded or is inconsistent."""


class FrameNotFoundError(ModelError, KeyError):
    """A frame (or joint) name that the robot model does not have."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class StackError(HidynError):
    """A task stack that cannot be built (unknown task, duplicate name, infeasible set-up)."""


class SimulationError(HidynError):
    """The physics simulation could not be set up or became invalid."""


__all__ = [
    "BackendNotAvailableError",
    "ConfigurationError",
    "FrameNotFoundError",
    "HidynError",
    "InputShapeError",
    "ModelError",
    "NonFiniteInputError",
    "SimulationError",
    "SolverError",
    "StackError",
    "UnknownBackendError",
]
