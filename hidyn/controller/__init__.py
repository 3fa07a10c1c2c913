"""Stacks of tasks by priority and the whole-body controller."""

from hidyn.controller.controller import ControlOutput, Controller, SafetyConfig
from hidyn.controller.stack import Stack
from hidyn.controller.stacks import STACKS, StackGains, build_stack

__all__ = ["ControlOutput", "Controller", "SafetyConfig", "STACKS", "Stack", "StackGains", "build_stack"]
