"""`mav-explore ros ...`: the ros2 commands that the venv lacks (the `ros2` CLI is not on PyPI), as thin rclpy
clients with the ros2 CLI's argument order, so that a ROS user's habits carry over:

  topic list [-t] [--include-hidden-topics] | echo NAME [TYPE] [--once] [--field a.b] | hz NAME [--window N] | info NAME [-v]
  node list [-a]
  param list [NODE] | get NODE NAME | set NODE NAME VALUE
  service list [--include-hidden-services] | call NAME TYPE [VALUES]
  action list | send_goal (or send-goal) NAME TYPE [GOAL]     feedback printed; Ctrl-C cancels the goal

Values are YAML ("{max_steps: 100}"). A name that is not on the graph is refused with the names that are (exit
code 1), once it has not appeared within --timeout seconds. echo and hz wait as long for the topic's publishers and
subscribe with the QoS they offer (a latched map is then received by a late joiner). A list, and topic info's
counts, look at the graph for --spin-time seconds (5: a new process needs a few seconds to discover the graph).
"""
from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
from contextlib import contextmanager

import rclpy
import yaml
from action_msgs.msg import GoalStatus
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType
from rclpy.action import ActionClient, get_action_names_and_types
from rclpy.node import Node
from rclpy.parameter import get_parameter_value, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.signals import SignalHandlerOptions

from mav_explore_bag.definitions import import_message_type
from mav_explore_bag.qos import subscription_profile

# A new process discovers the other participants one by one: the three nodes of mission.launch.xml took up to
# 3.6 s on the loaded 2-core VM (5 of 8 tries over 2 s, so 2 s listed some of them only).
SPIN_TIME_S = 5.0
LOOKUP_TIMEOUT_S = 10.0
PARAMETER_RESEND_S = 2.0
TRUNCATE_LENGTH = 128  # array elements printed, as ros2 topic echo prints them
# Services every node has (parameters) and those that make up an action: not what a user calls by hand.
PARAMETER_SERVICES = {"describe_parameters", "get_parameter_types", "get_parameters", "get_type_description",
                      "list_parameters", "set_parameters", "set_parameters_atomically"}
INTERRUPTED = 130  # the shell's code for a command ended by Ctrl-C


class NotOnGraph(LookupError):
    """A name the graph does not have; the message lists those it has."""

    def __init__(self, kind: str, name: str, present, owner: str = ""):
        """`owner`: whose names these are (a node's parameters), said after the kind."""
        listed = "\n  ".join(sorted(present)) or "(none)"
        of = f" of {owner}" if owner else ""
        super().__init__(f"{kind} '{name}'{of} is not on the graph; the {kind}s{of} that are:\n  {listed}")


def absolute(name: str) -> str:
    return name if name.startswith("/") else "/" + name


# ---- messages <-> plain data (YAML), from the types' own field lists ----

def to_plain(value, truncate: int = TRUNCATE_LENGTH):
    """A message (or field value) as dicts, lists and scalars; arrays longer than `truncate` end with '...'."""
    if hasattr(value, "get_fields_and_field_types"):
        return {name: to_plain(getattr(value, name), truncate) for name in value.get_fields_and_field_types()}
    if isinstance(value, (bytes, bytearray)):
        return value[0] if len(value) == 1 else list(value)  # a byte field holds one byte
    if hasattr(value, "__len__") and not isinstance(value, str):  # list, array.array, numpy array
        items = [to_plain(item, truncate) for item in value[:truncate]]
        return items + ["..."] if len(value) > truncate else items
    return value.item() if hasattr(value, "item") else value  # numpy scalars


def dump(plain) -> str:
    if isinstance(plain, (dict, list)):
        return yaml.safe_dump(plain, sort_keys=False, default_flow_style=False, width=120).rstrip("\n")
    return str(plain)


def _element_type(field_type: str) -> str:
    """'sequence<float>', 'float[4]', 'sequence<pkg/Type, 3>', 'string<=8' -> 'float', 'pkg/Type', 'string'."""
    if field_type.startswith("sequence<"):
        field_type = field_type[len("sequence<"):-1].split(",")[0]
    return field_type.split("[")[0].split("<=")[0]


def _coerce(field_type: str, value, where: str):
    """A YAML value as the field's Python type (YAML's 1 for a float field is 1.0, as ros2 takes it)."""
    element = _element_type(field_type)
    if "/" in element:
        message_class = import_message_type(element)
        if element != field_type:
            return [fill(message_class(), item, f"{where}[{i}]") for i, item in enumerate(value)]
        return fill(message_class(), value, where)
    convert = float if element in ("float", "double") else bool if element == "boolean" else \
        str if element in ("string", "wstring") else int
    try:
        return [convert(item) for item in value] if element != field_type else convert(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"field '{where}' is {field_type}: cannot take {value!r}") from exc


def fill(message, values, where: str = ""):
    """`message` with the fields of `values` (a mapping, possibly nested) set; unknown fields are refused,
    naming the fields there are."""
    if values is None:
        return message
    fields = message.get_fields_and_field_types()
    if not isinstance(values, dict):
        raise ValueError(f"'{where or type(message).__name__}' takes a mapping of its fields ({', '.join(fields)}), "
                         f"not {values!r}")
    for name, value in values.items():
        path = f"{where}.{name}" if where else name
        if name not in fields:
            raise ValueError(f"'{path}' is not a field of {type(message).__name__}; its fields: {', '.join(fields)}")
        try:
            setattr(message, name, _coerce(fields[name], value, path))
        except AssertionError as exc:  # rclpy's setters check ranges and sizes
            raise ValueError(f"field '{path}': {exc}") from exc
    return message


def parse_values(text: str | None):
    try:
        return yaml.safe_load(text) if text else None
    except yaml.YAMLError as exc:
        raise ValueError(f"values are not YAML: {exc}") from exc


def field_of(message, path: str | None):
    """The value at 'a.b.c' of a message; an unknown field is refused naming those there are."""
    value = message
    for part in (path.split(".") if path else []):
        fields = value.get_fields_and_field_types() if hasattr(value, "get_fields_and_field_types") else {}
        if part not in fields:
            raise ValueError(f"'{path}': '{part}' is not a field of {type(value).__name__}"
                             + (f"; its fields: {', '.join(fields)}" if fields else ""))
        value = getattr(value, part)
    return value


def interface_class(type_name: str, kind: str):
    """'pkg/srv/Type' (kind 'srv') or 'pkg/action/Type' -> its Python class."""
    parts = type_name.split("/")
    package, name = parts[0], parts[-1]
    try:
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ImportError, AttributeError, IndexError) as exc:
        raise ValueError(f"type '{type_name}' is not installed here") from exc


def same_type(given: str, on_graph: str) -> bool:
    """'pkg/srv/Type' and 'pkg/Type' name the same type."""
    def short(name: str) -> tuple[str, str]:
        parts = name.split("/")
        return parts[0], parts[-1]
    return short(given) == short(on_graph)


def rate_report(arrivals: list[float]) -> str | None:
    """ros2 topic hz's line from message arrival times (seconds): mean rate, min/max/std dev of the gaps."""
    if len(arrivals) < 2:
        return None
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
    mean = statistics.fmean(gaps)
    return (f"average rate: {1.0 / mean:.3f}\n\tmin: {min(gaps):.3f}s max: {max(gaps):.3f}s "
            f"std dev: {statistics.pstdev(gaps):.5f}s window: {len(arrivals)}")


# ---- the graph ----

@contextmanager
def graph_node():
    """A hidden rclpy node of this process's own; Ctrl-C stays a KeyboardInterrupt (so a goal can still be
    cancelled after it), and everything is shut down whatever happens."""
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node(f"_mav_explore_ros_{os.getpid()}")  # a leading underscore hides it, as ros2's own node is
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def spin_until(node, condition, seconds: float | None):
    """Spin until `condition()` is truthy (returned) or `seconds` passed (None returned; None: no limit)."""
    deadline = None if seconds is None else time.monotonic() + seconds
    while True:
        value = condition()
        if value or (deadline is not None and time.monotonic() >= deadline):
            return value or None
        rclpy.spin_once(node, timeout_sec=0.05)


def hidden(name: str) -> bool:
    """A name ros2 hides unless asked: one with a part that starts with '_' (an action's /_action/ topics and
    services, a hidden node's own)."""
    return any(part.startswith("_") for part in name.split("/"))


def node_names(node, include_hidden: bool = False) -> list[str]:
    return sorted({(ns.rstrip("/") + "/" + name) for name, ns in node.get_node_names_and_namespaces()
                   if include_hidden or not hidden(name)})


def topic_types(node) -> dict[str, list[str]]:
    return dict(node.get_topic_names_and_types())


def service_types(node) -> dict[str, list[str]]:
    """Every service on the graph, the parameter services and hidden ones (an action's) included."""
    return dict(node.get_service_names_and_types())


def called_services(node) -> dict[str, list[str]]:
    """The services a user calls by hand: those a refused name is answered with (no node's parameter services,
    no hidden ones)."""
    return {name: types for name, types in service_types(node).items()
            if name.rsplit("/", 1)[-1] not in PARAMETER_SERVICES and not hidden(name)}


def action_types(node) -> dict[str, list[str]]:
    return dict(get_action_names_and_types(node))


def look_up(node, kind: str, name: str, listing, timeout: float, shown=None):
    """The graph's entry for `name` (waiting up to `timeout` s for it to appear), or NotOnGraph listing what
    `shown` (default: `listing`) gives."""
    found = spin_until(node, lambda: listing(node).get(name), timeout)
    if found is None:
        raise NotOnGraph(kind, name, (shown or listing)(node))
    return found


def offered_qos(node, topic: str, timeout: float) -> list:
    """The QoS profiles of the topic's publishers, once one is discovered (waiting up to `timeout` s; [] if none
    came). A topic is on the graph as soon as any endpoint of it is, a subscription of another node say: a
    subscription made before its transient local publisher is known would be volatile and never get a latched
    message (the map) that was published before it."""
    found = spin_until(node, lambda: node.get_publishers_info_by_topic(topic), timeout)
    return [info.qos_profile for info in found or ()]


def check_type(kind: str, name: str, given: str | None, on_graph: list[str]) -> str:
    if given and not any(same_type(given, t) for t in on_graph):
        raise ValueError(f"{kind} '{name}' is of type {', '.join(on_graph)}, not {given}")
    return on_graph[0]


# ---- the verbs ----

def topic_list(args, node) -> int:
    spin_until(node, lambda: False, args.spin_time)
    for name, types in sorted(topic_types(node).items()):
        if hidden(name) and not args.include_hidden_topics:
            continue
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def topic_echo(args, node) -> int:
    name = absolute(args.topic_name)
    type_name = check_type("topic", name, args.message_type,
                           look_up(node, "topic", name, topic_types, args.timeout))
    message_class = import_message_type(type_name)
    field_of(message_class(), args.field)  # refuse a wrong field before waiting for messages
    received = []

    def on_message(message) -> None:
        received.append(message)
        print(dump(to_plain(field_of(message, args.field), args.truncate_length)))
        print("---", flush=True)

    node.create_subscription(message_class, name, on_message,
                             subscription_profile(offered_qos(node, name, args.timeout), 10))
    try:
        spin_until(node, lambda: args.once and received, None)
    except KeyboardInterrupt:
        pass
    return 0


def topic_hz(args, node) -> int:
    name = absolute(args.topic_name)
    message_class = import_message_type(look_up(node, "topic", name, topic_types, args.timeout)[0])
    arrivals: list[float] = []
    received = [0, 0]  # messages received in all, and when the last rate was printed

    def on_message(_data) -> None:
        arrivals.append(time.monotonic())
        del arrivals[:-args.window]
        received[0] += 1

    node.create_subscription(message_class, name, on_message,
                             subscription_profile(offered_qos(node, name, args.timeout), 10), raw=True)
    try:
        while True:
            spin_until(node, lambda: False, 1.0)
            # A rate is printed only when messages came since the last one: a topic gone quiet is said to be so,
            # not shown at the rate it had (ros2 topic hz prints no rate either then).
            report = rate_report(arrivals) if received[0] != received[1] else None
            received[1] = received[0]
            print(report or "no new messages", flush=True)
    except KeyboardInterrupt:
        return 0


def topic_info(args, node) -> int:
    name = absolute(args.topic_name)
    types = look_up(node, "topic", name, topic_types, args.timeout)
    # Counts are a list's: the topic is on the graph with its first endpoint, and the others (the mapper's
    # publisher behind three subscriptions, in a CI run) come in over the next seconds.
    spin_until(node, lambda: False, args.spin_time)

    def endpoints():
        return node.get_publishers_info_by_topic(name), node.get_subscriptions_info_by_topic(name)

    def named() -> bool:  # an endpoint is discovered a little before the node it belongs to
        return all(not e.node_name.startswith("_NODE_") for found in endpoints() for e in found)

    if args.verbose:
        spin_until(node, named, args.timeout)
    print(f"Type: {', '.join(types)}")
    for title, found in zip(("Publisher", "Subscription"), endpoints()):
        print(f"{title} count: {len(found)}")
        for info in found if args.verbose else ():
            print(f"  {info.node_namespace.rstrip('/')}/{info.node_name}: {info.qos_profile.reliability.name.lower()}"
                  f", {info.qos_profile.durability.name.lower()}")
    return 0


def name_list(listing, include_hidden: str | None = None):
    """The `list` verb of nodes, services or actions: the names `listing(node)` gives once the graph was looked
    at for --spin-time seconds, sorted, one a line; hidden names only where the argument `include_hidden` is
    given (as ros2's lists do)."""
    def run(args, node) -> int:
        spin_until(node, lambda: False, args.spin_time)
        names = listing(node)
        if include_hidden is not None and not getattr(args, include_hidden):
            names = [n for n in names if not hidden(n)]
        print("\n".join(sorted(names)))
        return 0
    return run


def _parameter_client(node, node_name: str, timeout: float):
    name = absolute(node_name)
    if spin_until(node, lambda: name in node_names(node), timeout) is None:
        raise NotOnGraph("node", name, node_names(node))
    client = AsyncParameterClient(node, name)
    if not client.wait_for_services(timeout_sec=timeout):
        raise NotOnGraph("parameter service of node", name, [])
    return name, client


def _answer(node, future):
    spin_until(node, future.done, None)
    return future.result()


def _parameter_answer(node, ask):
    """The answer to a parameter request, `ask()` giving its future; asked again every PARAMETER_RESEND_S (each is
    idempotent): Fast DDS drops a reply while the node's reply writer has not matched this new process yet."""
    asked = []
    while True:
        asked.append(ask())
        answered = spin_until(node, lambda: next((f for f in asked if f.done()), None), PARAMETER_RESEND_S)
        if answered is not None:
            return answered.result()


def _parameter_names(node, client) -> list[str]:
    return sorted(_parameter_answer(node, client.list_parameters).result.names)


def param_list(args, node) -> int:
    names = [absolute(args.node_name)] if args.node_name else None
    if names is None:
        spin_until(node, lambda: False, args.spin_time)
        names = node_names(node)
    for node_name in names:
        name, client = _parameter_client(node, node_name, args.timeout)
        print(f"{name}:")
        for parameter in _parameter_names(node, client):
            print(f"  {parameter}")
    return 0


def param_get(args, node) -> int:
    name, client = _parameter_client(node, args.node_name, args.timeout)
    values = _parameter_answer(node, lambda: client.get_parameters([args.parameter_name])).values
    if not values or values[0].type == ParameterType.PARAMETER_NOT_SET:  # none for an undeclared parameter
        raise NotOnGraph("parameter", args.parameter_name, _parameter_names(node, client), owner=name)
    value = values[0]
    kind = {ParameterType.PARAMETER_BOOL: "Boolean", ParameterType.PARAMETER_INTEGER: "Integer",
            ParameterType.PARAMETER_DOUBLE: "Double", ParameterType.PARAMETER_STRING: "String"}.get(value.type, "")
    python = parameter_value_to_python(value)
    print(f"{kind} value is: {python}" if kind else f"{dump(to_plain(python))}")
    return 0


def param_set(args, node) -> int:
    name, client = _parameter_client(node, args.node_name, args.timeout)
    if args.parameter_name not in _parameter_names(node, client):
        raise NotOnGraph("parameter", args.parameter_name, _parameter_names(node, client), owner=name)
    parameter = ParameterMsg(name=args.parameter_name, value=get_parameter_value(args.value))
    result = _parameter_answer(node, lambda: client.set_parameters([parameter])).results[0]
    if not result.successful:
        print(f"Setting parameter failed: {result.reason}", file=sys.stderr)
        return 1
    print("Set parameter successful")
    return 0


def service_call(args, node) -> int:
    name = absolute(args.service_name)
    type_name = check_type("service", name, args.service_type,
                           look_up(node, "service", name, service_types, args.timeout, shown=called_services))
    service = interface_class(type_name, "srv")
    request = fill(service.Request(), parse_values(args.values))
    client = node.create_client(service, name)
    spin_until(node, client.service_is_ready, None)
    print(f"requester: making request:\n{dump(to_plain(request))}\n")
    response = _answer(node, client.call_async(request))
    print(f"response:\n{dump(to_plain(response, args.truncate_length))}")
    return 0


def action_send_goal(args, node) -> int:
    name = absolute(args.action_name)
    type_name = check_type("action", name, args.action_type,
                           look_up(node, "action", name, action_types, args.timeout))
    action = interface_class(type_name, "action")
    goal = fill(action.Goal(), parse_values(args.goal))
    client = ActionClient(node, action, name)
    statuses = {value: key[len("STATUS_"):] for key, value in vars(GoalStatus).items() if key.startswith("STATUS_")}

    def on_feedback(message) -> None:
        print(f"Feedback:\n{dump(to_plain(message.feedback, args.truncate_length))}\n", flush=True)

    spin_until(node, client.server_is_ready, None)
    print(f"Sending goal:\n{dump(to_plain(goal))}\n", flush=True)
    handle = None
    try:
        handle = _answer(node, client.send_goal_async(goal, feedback_callback=on_feedback))
        if not handle.accepted:
            print("Goal was rejected.", file=sys.stderr)
            return 1
        print(f"Goal accepted with ID: {bytes(handle.goal_id.uuid).hex()}\n", flush=True)
        answer = _answer(node, handle.get_result_async())
        code = 0 if answer.status == GoalStatus.STATUS_SUCCEEDED else 1
    except KeyboardInterrupt:
        if handle is None or not handle.accepted:
            return INTERRUPTED
        print("Cancelling the goal...", flush=True)
        _answer(node, handle.cancel_goal_async())
        answer = _answer(node, handle.get_result_async())
        code = INTERRUPTED
    print(f"Result:\n{dump(to_plain(answer.result, args.truncate_length))}\n")
    print(f"Goal finished with status: {statuses.get(answer.status, answer.status)}", flush=True)
    return code


# ---- the command line ----

def add_parser(commands) -> None:
    parser = commands.add_parser("ros", help="the ros2 commands, for a venv without them",
                                 description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    groups = parser.add_subparsers(dest="group", required=True)

    def verb(group, name: str, run, help: str, aliases=()):
        sub = group.add_parser(name, help=help, aliases=list(aliases))
        sub.add_argument("--spin-time", type=float, default=SPIN_TIME_S,
                         help=f"seconds a list (and topic info's counts) looks at the graph (default {SPIN_TIME_S})")
        sub.add_argument("--timeout", type=float, default=LOOKUP_TIMEOUT_S,
                         help=f"seconds to wait for a named topic (and its publishers), node, service or action to "
                              f"appear (default {LOOKUP_TIMEOUT_S})")
        sub.set_defaults(run=lambda args: run_verb(run, args))
        return sub

    topic = groups.add_parser("topic", help="topics").add_subparsers(dest="verb", required=True)
    sub = verb(topic, "list", topic_list, "the topics on the graph")
    sub.add_argument("-t", "--show-types", action="store_true", help="with their types")
    sub.add_argument("--include-hidden-topics", action="store_true",
                     help="hidden topics too (a part of the name starts with '_', an action's /_action/ topics)")
    sub = verb(topic, "echo", topic_echo, "print a topic's messages (YAML, '---' between them)")
    sub.add_argument("topic_name")
    sub.add_argument("message_type", nargs="?", help="checked against the graph's")
    sub.add_argument("--once", action="store_true", help="print one message and exit")
    sub.add_argument("--field", help="print only this field (a.b.c)")
    sub.add_argument("--truncate-length", type=int, default=TRUNCATE_LENGTH, help="array elements printed")
    sub = verb(topic, "hz", topic_hz, "a topic's rate, every second")
    sub.add_argument("topic_name")
    sub.add_argument("--window", type=int, default=10000, help="messages the rate is taken over")
    sub = verb(topic, "info", topic_info, "a topic's type, publishers and subscriptions")
    sub.add_argument("topic_name")
    sub.add_argument("-v", "--verbose", action="store_true", help="each endpoint's node and QoS")

    node = groups.add_parser("node", help="nodes").add_subparsers(dest="verb", required=True)
    sub = verb(node, "list", name_list(lambda n: node_names(n, include_hidden=True), "all"),
               "the nodes on the graph")
    sub.add_argument("-a", "--all", action="store_true", help="hidden nodes too (a name that starts with '_')")

    param = groups.add_parser("param", help="parameters").add_subparsers(dest="verb", required=True)
    sub = verb(param, "list", param_list, "the parameters of a node (or of every node)")
    sub.add_argument("node_name", nargs="?")
    sub = verb(param, "get", param_get, "a parameter's value")
    sub.add_argument("node_name")
    sub.add_argument("parameter_name")
    sub = verb(param, "set", param_set, "set a parameter (value as YAML)")
    sub.add_argument("node_name")
    sub.add_argument("parameter_name")
    sub.add_argument("value")

    service = groups.add_parser("service", help="services").add_subparsers(dest="verb", required=True)
    sub = verb(service, "list", name_list(service_types, "include_hidden_services"),
               "the services on the graph (each node's parameter services included, as ros2 lists them)")
    sub.add_argument("--include-hidden-services", action="store_true",
                     help="hidden services too (a part of the name starts with '_', an action's /_action/ ones)")
    sub = verb(service, "call", service_call, "call a service once and print the response")
    sub.add_argument("service_name")
    sub.add_argument("service_type")
    sub.add_argument("values", nargs="?", help="the request's fields as YAML")
    sub.add_argument("--truncate-length", type=int, default=TRUNCATE_LENGTH, help="array elements printed")

    action = groups.add_parser("action", help="actions").add_subparsers(dest="verb", required=True)
    verb(action, "list", name_list(action_types), "the actions on the graph")
    sub = verb(action, "send_goal", action_send_goal, "send a goal, print its feedback and result; Ctrl-C cancels it",
               aliases=("send-goal",))
    sub.add_argument("action_name")
    sub.add_argument("action_type")
    sub.add_argument("goal", nargs="?", help="the goal's fields as YAML")
    sub.add_argument("-f", "--feedback", action="store_true", help="accepted for ros2's habit: feedback is always "
                     "printed")
    sub.add_argument("--truncate-length", type=int, default=TRUNCATE_LENGTH, help="array elements printed")


def run_verb(run, args) -> int:
    """Run a verb on a node of its own; a refused name or value is an error message and exit code 1, Ctrl-C
    (where a verb does not take it as its end) exit code 130."""
    try:
        with graph_node() as node:
            return run(args, node)
    except (NotOnGraph, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return INTERRUPTED
