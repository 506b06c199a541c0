"""What every mav_explore node shares: a main() that exits cleanly on SIGINT and SIGTERM, and parameters
declared with descriptions and ranges."""
from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from mav_explore_ros.settings import settings_of


DRAIN_LIMIT_S = 1.0  # nodes exit within 2 s of a signal under load, draining and closing included
EXIT_LIMIT_S = 3.0  # a node still running this long after a signal is ended, exit code 1 (DESIGN: exit within 3 s)
# What finish() scheduled (an action's result response) is spun and given this long to reach its client before
# the node is destroyed: with 0.1 s, a client under load waited 60 s for the result of a goal aborted by SIGTERM.
ANSWER_S = 0.5


class StartupError(RuntimeError):
    """A node cannot start with the parameters it was given; the message names the parameter."""


def use_own_prefix() -> None:
    """Let an entry point called by its full path (`.venv/bin/mav-explore`, no `activate`) find its own package:
    AMENT_PREFIX_PATH defaults to the prefix this Python runs in, where `make setup` installs the ament index."""
    if not os.environ.get("AMENT_PREFIX_PATH"):
        os.environ["AMENT_PREFIX_PATH"] = sys.prefix


def _init_ros(args: list[str], signal_handler_options: SignalHandlerOptions) -> None:
    """rclpy.init; StartupError for arguments ROS refuses (rcl would say so in a traceback), naming a missing
    parameter file."""
    for flag, path in zip(args, args[1:]):
        if flag == "--params-file" and not os.path.isfile(path):
            raise StartupError(f"parameter file '{path}' (--params-file) does not exist")
    try:
        rclpy.init(args=args, signal_handler_options=signal_handler_options)
    except _rclpy.RCLError as exc:
        raise StartupError(f"ROS refused the command line arguments: {exc}") from exc


def refuse_undeclared_parameters(node: Node) -> None:
    """StartupError naming every parameter given to the node (-p or a parameter file) that it does not declare,
    with those it does: a misspelt name must not leave the node running on the default."""
    # rclpy keeps the overrides given for this node's name only here (it has no public accessor).
    unknown = sorted(name for name in node._parameter_overrides if not node.has_parameter(name))
    if unknown:
        known = sorted(node.list_parameters([], 0).names)
        raise StartupError(f"{node.get_name()} has no parameter {', '.join(repr(n) for n in unknown)}; its "
                           f"parameters are: {', '.join(known)}")


def declare(node: Node, name: str, default: Any, description: str, low: float | None = None,
            high: float | None = None, dynamic: bool = False) -> Any:
    """Declare a parameter with its description and range; raise StartupError naming it when refused.

    Unless `dynamic` (the node applies a change when it is made), the parameter is read-only: ROS refuses a
    change with a message naming it, instead of the node accepting the value and ignoring it.
    """
    descriptor = ParameterDescriptor(description=description, read_only=not dynamic)
    if low is not None and high is not None:
        if isinstance(default, int) and not isinstance(default, bool):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high))]
        descriptor.additional_constraints = f"within [{low}, {high}]"
    try:
        return node.declare_parameter(name, default, descriptor).value
    except ParameterException as exc:
        allowed = f" (allowed: [{low}, {high}])" if low is not None else ""
        if isinstance(default, float) and "of type 'INTEGER'" in str(exc):
            # ROS types `-p x:=1` as an integer; say how to write it as the number the parameter is.
            raise StartupError(f"parameter '{name}' is a floating-point number{allowed}: write it with a decimal "
                               f"point (e.g. 1.0, not 1); {exc}") from exc
        raise StartupError(f"parameter '{name}' refused: {exc}{allowed}") from exc


def declare_settings(node: Node, config_class, skip: Iterable[str] = (), dynamic: Iterable[str] = (),
                     only: Iterable[str] | None = None) -> dict[str, Any]:
    """Declare a parameter for every setting of `config_class` (mav_explore_ros.settings), or those in `only`, but
    `skip`, with the field's default, description and range; the values given, by name. A string outside the
    field's choices is refused here, naming them; the other checks are the config's own (its constructor)."""
    values = {}
    fields = settings_of(config_class)
    unknown = set(only or ()) - set(fields)
    if unknown:
        raise ValueError(f"{config_class.__name__} has no settings {sorted(unknown)}")
    for name, spec in fields.items():
        if name in skip or (only is not None and name not in only):
            continue
        meta = spec.metadata
        choices = meta["choices"]
        description = meta["description"] + (f" (one of: {', '.join(choices)})" if choices else "")
        value = declare(node, name, spec.default, description, meta["low"], meta["high"], dynamic=name in dynamic)
        if choices and value not in choices:
            raise StartupError(f"parameter '{name}' must be one of {', '.join(choices)}, got {value!r}")
        values[name] = value
    return values


_stop = threading.Event()


def stop_requested() -> bool:
    """True once SIGINT or SIGTERM arrived in a node run by spin_node: long waits should give up."""
    return _stop.is_set()


def _drain(executor: SingleThreadedExecutor, node: Node, quiet_s: float) -> None:
    limit = time.monotonic() + DRAIN_LIMIT_S
    quiet_until, seen = time.monotonic() + quiet_s, node.activity()
    while time.monotonic() < min(quiet_until, limit) and rclpy.ok():
        executor.spin_once(timeout_sec=0.02)
        if node.activity() != seen:
            quiet_until, seen = time.monotonic() + quiet_s, node.activity()


def _finish(executor: SingleThreadedExecutor, done: Callable[[], bool]) -> None:
    """Spin until `done()`, within DRAIN_LIMIT_S, then ANSWER_S more for the answers that it scheduled."""
    limit = time.monotonic() + DRAIN_LIMIT_S
    while not done() and time.monotonic() < limit and rclpy.ok():
        executor.spin_once(timeout_sec=0.02)
    answered = time.monotonic() + ANSWER_S
    while time.monotonic() < answered and rclpy.ok():
        executor.spin_once(timeout_sec=0.02)


def spin_node(factory: Callable[[], Node], args: list[str] | None = None, drain_s: float = 0.0,
              own_signals: bool = False) -> int:
    """Build a node and spin it until SIGINT/SIGTERM or shutdown; always destroy it and shut rclpy down.

    The signals only ask to stop (`stop_requested()`): spinning ends after the callback that runs, then the node
    is destroyed, and only then is rclpy shut down. rclpy's own handlers shut the context down at once, under a
    callback that was still publishing ("Failed to publish: publisher's context is invalid" from a mapper_node
    stepping when Ctrl-C came), or tear apart a callback that waits on another rclpy context. While the node is
    still being built (imports included), a signal ends the building at once, unless the node drains.
    (`own_signals` is kept for the callers that ask for this explicitly; every node has it now.)
    With `drain_s` as well, the node goes on taking what has already arrived (a recorder's last messages) until
    its `activity()` count has not changed for drain_s seconds, within DRAIN_LIMIT_S in all, then exits. A node
    with a `finish()` method ends what it serves on a signal (an action's goal, whose client then gets a result):
    finish() returns the condition that this is done, spun for within DRAIN_LIMIT_S. After a signal the process
    ends as soon as the node is destroyed, and one that is still running EXIT_LIMIT_S after the first signal is
    ended with exit code 1 and every thread's stack on stderr, so that no node hangs on a signal. A StartupError
    (a parameter refused or not declared by the node, a missing parameter file, arguments ROS cannot parse) ends
    the process with exit code 2 and its message on stderr; otherwise the exit code is the node's `exit_code`
    (default 0).
    """
    building = [True]

    def on_signal(*_) -> None:
        if _stop.is_set():
            # A second Ctrl-C: the first one's exit is under way (and bounded by the watchdog). Raising here would
            # interrupt its clean-up (rclpy's shutdown, a destructor) with a traceback and another exit code.
            return
        # faulthandler's watchdog is a C thread of its own: it ends the process whatever the interpreter or DDS is
        # doing (stuck in a wait, a callback or a thread that never ends), printing every stack first.
        faulthandler.dump_traceback_later(EXIT_LIMIT_S, exit=True)
        _stop.set()
        if building[0] and not drain_s:
            raise KeyboardInterrupt  # a slow constructor is not waited for (exits within 3 s of a signal)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)  # before rclpy.init: rclpy's handlers (a shutdown) call it after theirs
    use_own_prefix()
    node = None
    try:
        _init_ros(sys.argv if args is None else args, SignalHandlerOptions.NO)
        node = factory()
        refuse_undeclared_parameters(node)
        building[0] = False
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not _stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        if _stop.is_set() and hasattr(node, "finish"):
            _finish(executor, node.finish())
        if drain_s:
            _drain(executor, node, drain_s)
    except StartupError as exc:
        return _refused(exc)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        # A context shut down by someone else (rclpy.shutdown in a callback) under the node's feet: then it is an
        # exit, not a failure, but what was raised is still said.
        if rclpy.ok():
            raise
        print(f"after shutdown: {type(exc).__name__}: {exc}", file=sys.stderr)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    code = getattr(node, "exit_code", 0)
    if _stop.is_set():
        # All is cleaned up: the interpreter's own teardown, which took 3 to 6 s in a process holding torch on the
        # loaded 2-core VM, is skipped so that a signalled node exits at once.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _refused(exc: StartupError) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return 2
