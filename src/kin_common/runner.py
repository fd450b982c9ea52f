"""Console-script entry point shared by every node: standard --ros-args, clean shutdown on
SIGINT/SIGTERM, and user errors (bad parameters, missing files) as one line with exit code 2."""

from __future__ import annotations

import gc
import os
import signal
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
from rclpy.signals import SignalHandlerOptions

from kin_common.errors import KinError
from kin_common.memory import node_allocator_settings

EXIT_USAGE = 2
EXECUTORS = ("events", "single_threaded")


def make_executor(context: Context, kind: str | None = None):
    """The executor for a node process. The EventsExecutor (rclpy.experimental) costs about a
    third of the SingleThreadedExecutor's CPU per message, which is most of a lockstep loop's
    time; KIN_EXECUTOR=single_threaded falls back to the standard one."""
    kind = kind or os.environ.get("KIN_EXECUTOR", "events")
    if kind not in EXECUTORS:
        raise KinError(f"KIN_EXECUTOR: got {kind!r}; allowed: {', '.join(EXECUTORS)}")
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def shut_down(context: Context, executor, nodes: list[Node]) -> None:
    """Close (their own resources: PyBullet clients, stores), remove and destroy `nodes` newest
    first, then the executor and the context: the order rclpy's own tests use."""
    for n in reversed(nodes):
        close = getattr(n, "close", None)
        if callable(close):
            close()
        executor.remove_node(n)
        n.destroy_node()
    executor.shutdown()
    if context.ok():
        context.try_shutdown()


def run_node(make_node: Callable[[Context], Node], argv: list[str] | None = None) -> int:
    """Create the node with its own Context and spin it until shutdown. Returns the exit code."""
    argv = sys.argv if argv is None else argv
    node_allocator_settings()  # a node runs for hours: freed buffers must go back to the OS
    context = Context()
    try:
        rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as e:  # malformed --ros-args are reported by rcl as RCLError
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return EXIT_USAGE
    node = executor = None
    try:
        executor = make_executor(context)
        node = make_node(context)
        executor.add_node(node)
        # Everything allocated so far (modules, the node) lives as long as the process: keep it
        # out of the cyclic collector, whose full passes over it took ~35 ms each (learner).
        gc.collect()  # start-up garbage is not kept forever
        gc.freeze()
        # SIGINT/SIGTERM only set a flag, so a stop never lands in the middle of a callback;
        # the loop notices within one spin. spin_once in a loop, not spin(): rclpy 7.1.6's
        # EventsExecutor.spin() can miss callbacks.
        stop = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, frame: stop.append(signum))
        # The handler runs only when a spin returns to Python, so this timeout is how long an
        # idle node takes to notice a stop: 0.05 s. At 0.2 s, stopping a run's nodes took 0.19 s
        # of a ~0.9 s run (bench/run_overhead.py; now 0.07 s). An idle simulator node then uses
        # 0.45 % of a core instead of 0.25 %.
        while context.ok() and not stop:
            executor.spin_once(timeout_sec=0.05)
        return 0
    except (KinError, ParameterException, InvalidParameterValueException, InvalidParameterTypeException) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if executor is not None:
            shut_down(context, executor, [node] if node is not None else [])
        elif context.ok():
            context.try_shutdown()
