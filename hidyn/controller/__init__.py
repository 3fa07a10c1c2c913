"""Stacks of tasks by priority, the whole-body controller, and the paper's baseline."""

from hidyn.controller.baseline import BaselineController
from hidyn.controller.controller import Controller
from hidyn.controller.output import ControlMode, ControlOutput
from hidyn.controller.paper_stacks import STACKS, StackGains, build_stack
from hidyn.controller.safety import SafeCommand, SafetyConfig
from hidyn.controller.stack import Stack

__all__ = [
    "STACKS",
    "BaselineController",
    "ControlMode",
    "ControlOutput",
    "Controller",
    "SafeCommand",
    "SafetyConfig",
    "Stack",
    "StackGains",
    "build_stack",
]
