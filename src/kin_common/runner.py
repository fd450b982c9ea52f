"""Console-script entry point shared by every node: standard --ros-args, clean shutdown on
SIGINT/SIGTERM, and user errors (bad parameters, missing files) as one line with exit code 2."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.context import Context
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from kin_common.errors import KinError

EXIT_USAGE = 2


def run_node(make_node: Callable[[Context], Node], argv: list[str] | None = None) -> int:
    """Create the node with its own Context and spin it until shutdown. Returns the exit code."""
    argv = sys.argv if argv is None else argv
    context = Context()
    try:
        rclpy.init(args=argv, context=context)
    except Exception as e:  # malformed --ros-args are reported by rcl as RCLError
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return EXIT_USAGE
    node = None
    executor = SingleThreadedExecutor(context=context)
    try:
        node = make_node(context)
        executor.add_node(node)
        executor.spin()
        return 0
    except (KinError, ParameterException, InvalidParameterValueException, InvalidParameterTypeException) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        close = getattr(node, "close", None)
        if callable(close):
            close()
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        if context.ok():
            context.try_shutdown()
