"""`mav-explore launch FILE [NAME:=VALUE ...]`: a ROS 2 XML launch file run in this venv, where `ros2 launch` is
missing (it is not on PyPI). The same files run unchanged with `ros2 launch mav_explore FILE` on a ROS 2 install.

FILE is a path, or the name of one of this package's files (mission.launch.xml, learn.launch.xml,
live.launch.xml, record.launch.xml). Every node is its own process, found the way `ros2 run` finds it; its output
lines are printed prefixed with its name, and kept in a log folder. On Ctrl-C (SIGINT or SIGTERM), or when a node
marked on_exit="shutdown" ends, the others are stopped within 2 s (SIGINT, then SIGKILL); the exit code is the
first failure's (a node killed by a signal counts as 128 + the signal), 0 when none failed.

Only this subset of the launch XML is read, anything else is refused by name before a process starts:
<launch>; <arg name default description> with <choice value>; <let name value>; <group if> (scoped, as in ROS);
<push-ros-namespace namespace>; <node pkg exec name namespace on_exit="shutdown"> with <param name value>,
<param from="FILE.yaml"> and <remap from to>; substitutions $(var NAME), $(find-pkg-share PKG) and
$(eval 'A OP B') comparing two integers (==, !=, <, <=, >, >=), $(equals A B) (true when the two are the same text).
"""
from __future__ import annotations

import argparse
import os
import re
import shlex
import signal
import sys
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

from mav_explore_cli.processes import NodeProcess, ros2_run_path, stop_all

PACKAGE = "mav_explore"
STOP_GRACE_S = 2.0  # the nodes exit within 2 s of a signal under load (their own drain included)

# element -> the attributes it may have, and the elements it may hold
ATTRIBUTES = {
    "launch": set(),
    "arg": {"name", "default", "description"},
    "choice": {"value"},
    "let": {"name", "value"},
    "group": {"if"},
    "push-ros-namespace": {"namespace"},
    "node": {"pkg", "exec", "name", "namespace", "on_exit"},
    "param": {"name", "value", "from"},
    "remap": {"from", "to"},
}
CHILDREN = {
    "launch": {"arg", "let", "group", "push-ros-namespace", "node"},
    "group": {"let", "group", "push-ros-namespace", "node"},
    "arg": {"choice"},
    "node": {"param", "remap"},
}
SUBSTITUTIONS = ("var", "find-pkg-share", "eval", "equals")
COMPARISON = re.compile(r"\s*(-?\d+)\s*(==|!=|<=|>=|<|>)\s*(-?\d+)\s*")
NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")


class LaunchError(ValueError):
    """A launch file (or its arguments) this launcher does not run; the message names what and where."""


@dataclass(frozen=True)
class LaunchNode:
    """One `node` of a launch file, its substitutions done: what `ros2 launch` would start."""
    package: str
    executable: str
    path: str  # the executable `ros2 run` would start
    name: str | None  # None: the node's own name
    namespace: str | None  # absolute; None: the root
    parameters: tuple  # in the file's order (later ones win): a Path is a parameter file, a (name, value) a value
    remappings: tuple[tuple[str, str], ...]
    shutdown_on_exit: bool

    @property
    def label(self) -> str:
        """The node's full name without the leading slash: what its output lines are prefixed with."""
        return f"{(self.namespace or '').strip('/')}/{self.name or self.executable}".lstrip("/")

    def command(self) -> list[str]:
        """The command line, as launch_ros builds it: name and namespace remaps, parameters, remaps."""
        ros_args = ["-r", f"__node:={self.name}"] if self.name else []
        if self.namespace:
            ros_args += ["-r", f"__ns:={self.namespace}"]
        for parameter in self.parameters:
            if isinstance(parameter, Path):
                ros_args += ["--params-file", str(parameter)]
            else:
                name, value = parameter
                ros_args += ["-p", f"{name}:={value or repr('')}"]  # an empty value is the empty string
        for source, target in self.remappings:
            ros_args += ["-r", f"{source}:={target}"]
        return [self.path, "--ros-args", *ros_args]


def parse_arguments(words: list[str]) -> dict[str, str]:
    """`name:=value` words of the command line, as `ros2 launch` takes them."""
    arguments = {}
    for word in words:
        name, sep, value = word.partition(":=")
        if not sep or not name:
            raise LaunchError(f"launch arguments are written NAME:=VALUE, got '{word}'")
        arguments[name] = value
    return arguments


def launch_file_path(name: str) -> Path:
    """A path as it is, else a file of this package's share folder's launch/ (where `ros2 launch` looks)."""
    path = Path(name)
    if path.exists() or path.parent != Path("."):
        return path
    return Path(get_package_share_directory(PACKAGE)) / "launch" / name


def read_launch_file(path: Path, arguments: dict[str, str]) -> list[LaunchNode]:
    """The nodes the file starts with these arguments, in the file's order. Raises LaunchError for anything
    outside the subset, an argument it does not declare or a value outside its choices, an executable the ament
    index does not know, a missing parameter file, or two nodes of the same name."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise LaunchError(f"{path}: {exc}") from exc
    if root.tag != "launch":
        raise LaunchError(f"{path}: the root element is <{root.tag}>, not <launch>")
    reading = _Reading(path, arguments)
    reading.children(root, {}, None)
    unknown = sorted(set(arguments) - reading.declared)
    if unknown:
        raise LaunchError(f"{path.name} has no argument {', '.join(unknown)} (its arguments: "
                          f"{', '.join(sorted(reading.declared)) or 'none'})")
    labels = [node.label for node in reading.nodes]
    twice = sorted({label for label in labels if labels.count(label) > 1})
    if twice:
        raise LaunchError(f"{path.name} starts more than one node named {', '.join('/' + t for t in twice)}")
    return reading.nodes


class _Reading:
    """One pass over a launch file: the declared arguments and the nodes found so far."""

    def __init__(self, path: Path, arguments: dict[str, str]):
        self.path, self.arguments = path, arguments
        self.declared: set[str] = set()
        self.nodes: list[LaunchNode] = []

    def children(self, element: ET.Element, variables: dict[str, str], namespace: str | None) -> None:
        """Read the children of `element`; `variables` and `namespace` are this scope's (a group copies them)."""
        for child in element:
            self.check(child, element.tag)
            if child.tag == "arg":
                self.argument(child, variables)
            elif child.tag == "let":
                variables[self.expand(child, "name", variables)] = self.expand(child, "value", variables)
            elif child.tag == "push-ros-namespace":
                namespace = join_namespace(namespace, self.expand(child, "namespace", variables))
            elif child.tag == "group":
                if "if" not in child.attrib or self.condition(child, variables):
                    self.children(child, dict(variables), namespace)
            else:
                self.nodes.append(self.node(child, variables, namespace))

    def check(self, element: ET.Element, parent: str) -> None:
        if element.tag not in CHILDREN.get(parent, ()):
            allowed = ", ".join(f"<{tag}>" for tag in sorted(CHILDREN.get(parent, ()))) or "nothing"
            raise LaunchError(f"{self.path.name}: <{element.tag}> inside <{parent}> is not supported by this launcher "
                              f"(<{parent}> may hold {allowed})")
        extra = sorted(set(element.attrib) - ATTRIBUTES[element.tag])
        if extra:
            raise LaunchError(f"{self.path.name}: <{element.tag}> attribute '{extra[0]}' is not supported by this "
                              f"launcher (<{element.tag}> may have {', '.join(sorted(ATTRIBUTES[element.tag]))})")

    def required(self, element: ET.Element, attribute: str) -> str:
        if attribute not in element.attrib:
            raise LaunchError(f"{self.path.name}: <{element.tag}> needs the attribute '{attribute}'")
        return element.attrib[attribute]

    def expand(self, element: ET.Element, attribute: str, variables: dict[str, str]) -> str:
        return substitute(self.required(element, attribute), variables, f"{self.path.name}: <{element.tag} "
                                                                          f"{attribute}>")

    def argument(self, element: ET.Element, variables: dict[str, str]) -> None:
        name = self.required(element, "name")
        for choice in element:
            self.check(choice, "arg")
        choices = [self.required(choice, "value") for choice in element]
        if name in self.arguments:
            value = self.arguments[name]
        elif "default" in element.attrib:
            value = self.expand(element, "default", variables)
        else:
            raise LaunchError(f"{self.path.name}: argument '{name}' has no default: give it as {name}:=VALUE")
        if choices and value not in choices:
            raise LaunchError(f"{self.path.name}: argument '{name}' must be one of {', '.join(choices)}, got "
                              f"'{value}'")
        self.declared.add(name)
        variables[name] = value

    def condition(self, element: ET.Element, variables: dict[str, str]) -> bool:
        """An `if` as ros2 launch evaluates it: true/false/1/0 after substitution, anything else refused."""
        value = self.expand(element, "if", variables).strip().lower()
        if value not in ("true", "false", "1", "0"):
            raise LaunchError(f"{self.path.name}: <{element.tag} if> must be true, false, 1 or 0, got '{value}'")
        return value in ("true", "1")

    def node(self, element: ET.Element, variables: dict[str, str], namespace: str | None) -> LaunchNode:

        package, executable = self.expand(element, "pkg", variables), self.expand(element, "exec", variables)
        try:
            path = ros2_run_path(executable, package)
        except (FileNotFoundError, LookupError) as exc:  # LookupError: a package the ament index does not have
            raise LaunchError(f"{self.path.name}: <node pkg='{package}' exec='{executable}'>: {exc}") from exc
        on_exit = element.get("on_exit")
        if on_exit not in (None, "shutdown"):
            raise LaunchError(f"{self.path.name}: <node on_exit> must be 'shutdown' (as in ros2 launch), got "
                              f"'{on_exit}'")
        parameters, remappings = [], []
        for child in element:
            self.check(child, "node")
            for nested in child:  # a nested parameter, say: refused by name
                self.check(nested, child.tag)
            if child.tag == "remap":
                remappings.append((self.expand(child, "from", variables), self.expand(child, "to", variables)))
            elif ("from" in child.attrib) == ("name" in child.attrib):
                raise LaunchError(f"{self.path.name}: <param> of {executable} needs either 'name' and 'value' or "
                                  f"'from' (nested parameters are not supported by this launcher)")
            elif "from" in child.attrib:
                file = Path(self.expand(child, "from", variables))
                if not file.is_file():
                    raise LaunchError(f"{self.path.name}: parameter file of {executable} not found: {file}")
                parameters.append(file)
            else:
                parameters.append((self.expand(child, "name", variables), self.expand(child, "value", variables)))
        name = self.expand(element, "name", variables) if "name" in element.attrib else None
        node_namespace = self.expand(element, "namespace", variables) if "namespace" in element.attrib else None
        return LaunchNode(package, executable, path, name, join_namespace(namespace, node_namespace),
                          tuple(parameters), tuple(remappings), on_exit == "shutdown")


def join_namespace(base: str | None, namespace: str | None) -> str | None:
    """`namespace` under `base` unless it is absolute, made absolute, without a trailing slash (launch_ros's
    rule)."""
    if namespace is None:
        return base
    joined = namespace if not base or namespace.startswith("/") else f"{base.rstrip('/')}/{namespace}"
    joined = joined.rstrip("/")
    return joined if joined.startswith("/") else "/" + joined


def substitute(text: str, variables: dict[str, str], where: str) -> str:
    """`text` with its $(...) substitutions done (nested ones too, inside '...' arguments)."""
    value, _ = _expand(text, 0, variables, where, stops="")
    return value


def _expand(text: str, i: int, variables: dict[str, str], where: str, stops: str) -> tuple[str, int]:
    """Text from i up to the first of `stops` outside substitutions: (expanded text, index of that stop)."""
    parts = []
    while i < len(text) and text[i] not in stops:
        if text.startswith("$(", i):
            value, i = _substitution(text, i + 2, variables, where)
            parts.append(value)
        else:
            parts.append(text[i])
            i += 1
    return "".join(parts), i


def _substitution(text: str, i: int, variables: dict[str, str], where: str) -> tuple[str, int]:
    """The substitution whose name starts at i (just after '$('): (its value, the index after its ')')."""
    match = NAME.match(text, i)
    kind = match.group() if match else ""
    if kind not in SUBSTITUTIONS:
        raise LaunchError(f"{where}: substitution $({kind or text[i:i + 10]}) is not supported by this launcher "
                          f"(only {', '.join(f'$({s})' for s in SUBSTITUTIONS)})")
    i, arguments = match.end(), []
    while True:
        while i < len(text) and text[i].isspace():
            i += 1
        if i >= len(text):
            raise LaunchError(f"{where}: $({kind} ...) is not closed in '{text}'")
        if text[i] == ")":
            break
        if text[i] == "'":
            argument, i = _expand(text, i + 1, variables, where, stops="'")
            if i >= len(text):
                raise LaunchError(f"{where}: a quote is not closed in '{text}'")
            i += 1
        else:
            argument, i = _expand(text, i, variables, where, stops=" \t\n)")
        arguments.append(argument)
    if kind == "equals":  # as ros2 launch's EqualsSubstitution: 'true' or 'false'
        if len(arguments) != 2:
            raise LaunchError(f"{where}: $(equals) takes two arguments, got {len(arguments)} in '{text}'")
        return str(arguments[0] == arguments[1]).lower(), i + 1
    if len(arguments) != 1:
        raise LaunchError(f"{where}: $({kind}) takes one argument, got {len(arguments)} in '{text}'")
    return _apply(kind, arguments[0], variables, where), i + 1


def _apply(kind: str, argument: str, variables: dict[str, str], where: str) -> str:
    if kind == "var":
        if argument not in variables:
            raise LaunchError(f"{where}: $(var {argument}): no such argument or let (known: "
                              f"{', '.join(sorted(variables)) or 'none'})")
        return variables[argument]
    if kind == "find-pkg-share":
        try:
            return get_package_share_directory(argument)
        except PackageNotFoundError as exc:
            raise LaunchError(f"{where}: $(find-pkg-share {argument}): {exc}") from exc
    match = COMPARISON.fullmatch(argument)
    if match is None:
        raise LaunchError(f"{where}: this launcher's $(eval) only compares two integers (e.g. '3 >= 2'), got "
                          f"'{argument}'")
    left, operator, right = int(match.group(1)), match.group(2), int(match.group(3))
    return str({"==": left == right, "!=": left != right, "<": left < right, "<=": left <= right, ">": left > right,
                ">=": left >= right}[operator])


def exit_status(returncode: int) -> int:
    """A process's exit code as a shell reports it: 128 + the signal for one killed by a signal."""
    return 128 - returncode if returncode < 0 else returncode


class Supervisor:
    """The nodes of a launch file, each its own process, started in the file's order and watched."""

    def __init__(self, nodes: list[LaunchNode], log_dir: Path, echo: Callable[[str], None] | None,
                 grace: float = STOP_GRACE_S):
        self.nodes, self.log_dir, self.echo, self.grace = nodes, log_dir, echo, grace
        self.processes = []
        self.exit_codes: dict[str, int] = {}  # by node label, in the order they were seen to exit
        self.first_failure = 0
        self._lock = threading.Lock()

    def say(self, line: str) -> None:
        if self.echo is not None:
            with self._lock:
                self.echo(line)

    def start(self) -> "Supervisor":
        for node in self.nodes:
            prefix = f"[{node.label}] "
            echo = None if self.echo is None else (lambda line, prefix=prefix: self.say(prefix + line))
            process = NodeProcess(node.label, node.command(), self.log_dir, echo=echo)
            self.processes.append(process)
            self.say(f"[launch] {node.label} started (pid {process.pid}): {shlex.join(node.command())}")
        return self

    def watch(self) -> bool:
        """Take note of the nodes that ended since the last look. False once the launch is over: a node marked
        on_exit="shutdown" ended, or none is left."""
        over = False
        for node, process in zip(self.nodes, self.processes):
            code = process.proc.poll()
            if code is None or node.label in self.exit_codes:
                continue
            process.wait_output()
            self._ended(node.label, code)
            over = over or node.shutdown_on_exit
        return not over and len(self.exit_codes) < len(self.processes)

    def _ended(self, label: str, code: int, stopped: bool = False) -> None:
        self.exit_codes[label] = code
        failed = code != 0 and not (stopped and code == -signal.SIGINT)  # killed by our own SIGINT: stopped
        if failed and not self.first_failure:
            self.first_failure = exit_status(code)
        self.say(f"[launch] {label} exited with code {code}" + (" (stopped)" if stopped and not failed else ""))

    def stop(self) -> int:
        """Stop the nodes still running (SIGINT, SIGKILL after `grace` s); the first failure's exit code."""
        self.watch()
        running = [(node, process) for node, process in zip(self.nodes, self.processes)
                   if node.label not in self.exit_codes]
        if running:
            self.say(f"[launch] stopping {', '.join(node.label for node, _ in running)}")
        killed = stop_all([process for _, process in running], signal.SIGINT, self.grace)
        for node, process in running:
            if process in killed:
                self.say(f"[launch] {node.label} did not exit within {self.grace} s of SIGINT: killed")
            self._ended(node.label, process.proc.returncode, stopped=process not in killed)
        return self.first_failure


def default_log_dir() -> Path:
    """Where ROS keeps logs (ROS_LOG_DIR, else ROS_HOME/log, else ~/.ros/log), one folder per launch."""
    base = os.environ.get("ROS_LOG_DIR") or Path(os.environ.get("ROS_HOME", Path.home() / ".ros")) / "log"
    return Path(base) / f"mav_explore_launch_{time.strftime('%Y-%m-%d-%H-%M-%S')}_{os.getpid()}"


def add_parser(commands) -> None:
    parser = commands.add_parser("launch", help="run a ROS 2 XML launch file (as ros2 launch would)",
                                 description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("file", help="a launch file, or the name of one in this package's share/mav_explore/launch")
    parser.add_argument("arguments", nargs="*", metavar="NAME:=VALUE", help="the launch file's arguments")
    parser.add_argument("--print", action="store_true", help="print each node's command line and exit")
    parser.set_defaults(run=run)


def run(args) -> int:
    try:
        path = launch_file_path(args.file)
        nodes = read_launch_file(path, parse_arguments(args.arguments))
    except LaunchError as exc:
        print(f"mav-explore launch: {exc}", file=sys.stderr)
        return 2
    if args.print:
        for node in nodes:
            print(shlex.join(node.command()))
        return 0
    asked_to_stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda number, _: asked_to_stop.append(number))
    log_dir = default_log_dir()
    supervisor = Supervisor(nodes, log_dir, echo=lambda line: print(line, flush=True))
    supervisor.say(f"[launch] {path}: {len(nodes)} nodes, logs in {log_dir}")
    try:
        supervisor.start()
        while not asked_to_stop and supervisor.watch():
            time.sleep(0.05)
    finally:
        code = supervisor.stop()
    return code
