"""Declaring ROS parameters with descriptors and ranges in one line each."""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from kin_common.errors import ConfigError


def declare(node: Node, name: str, default, description: str, *, lo=None, hi=None, choices=None,
            read_only: bool = True):
    """Declare a parameter and return its value, validated against its range or choices."""
    desc = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if lo is not None and isinstance(default, bool) is False:
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    if choices:
        desc.additional_constraints = "one of: " + ", ".join(map(str, choices))
    value = node.declare_parameter(name, default, desc).value
    if choices and value not in choices:
        raise ConfigError(f"{node.get_name()}.{name}", value, ", ".join(map(str, choices)))
    return value
