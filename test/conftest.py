"""Harness for tests against real nodes: each node is a separate process found through the ament index the way
`ros2 run` finds it, waited for on the ROS graph, and stopped by its PID whatever the test's outcome."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

# DDS stays on this machine, in a domain of this test run's own (unless the caller chose one).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

REPO = Path(__file__).resolve().parents[1]
MAPS = REPO.parent / "shared" / "maps"
GRAPH_TIMEOUT_S = 30.0


def ros2_run_path(executable: str, package: str = "mav_explore") -> str:
    """What `ros2 run <package> <executable>` executes: <prefix>/lib/<package>/<executable> of the ament index."""
    from ament_index_python.packages import get_package_prefix
    path = Path(get_package_prefix(package)) / "lib" / package / executable
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise FileNotFoundError(f"no executable '{executable}' in package '{package}' ({path})")
    return str(path)


def wait_until(condition, timeout: float, what: str, spin_node=None, process: "NodeProcess | None" = None):
    """Spin (or poll) until `condition()` is truthy; fail naming `what` after `timeout` seconds."""
    import rclpy
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if process is not None and process.proc.poll() is not None:
            raise AssertionError(f"{process.name} exited ({process.proc.returncode}) while waiting for {what}:\n"
                                 f"{process.output()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        if spin_node is not None:
            rclpy.spin_once(spin_node, timeout_sec=0.05)
        else:
            time.sleep(0.02)  # polling a process, not waiting on the graph


class NodeProcess:
    """A project executable in its own process, with its output kept in a file for failure messages."""

    def __init__(self, name: str, command: list[str], log_dir: Path, env: dict | None = None):
        self.name = name
        self.log = log_dir / f"{name}-{time.monotonic_ns()}.log"
        with open(self.log, "wb") as out:
            self.proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         env={**os.environ, **(env or {})})

    @property
    def pid(self) -> int:
        return self.proc.pid

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 3.0) -> float:
        """Signal the process by PID and wait for it; kill it after `timeout`. Returns seconds it took to exit."""
        if self.proc.poll() is not None:
            return 0.0
        start = time.monotonic()
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return float("inf")
        return time.monotonic() - start


@pytest.fixture(scope="session")
def ros():
    """rclpy in the test process, with one probe node for graph queries and test traffic."""
    import rclpy
    from rclpy.node import Node
    rclpy.init()
    node = Node("test_probe")
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


@pytest.fixture
def start_node(tmp_path, ros):
    """start_node(executable, ros_args=[...], node_name=..., namespace=..., prefix=[...], command=[...])
    -> NodeProcess, once its node is on the graph. `prefix` wraps the executable (strace, say); `command`
    replaces it (a test peer script)."""
    started: list[NodeProcess] = []

    def start(executable: str, ros_args: list[str] = (), node_name: str | None = None, namespace: str = "/",
              prefix: list[str] = (), command: list[str] | None = None, wait: bool = True) -> NodeProcess:
        argv = [*prefix, *(command or [ros2_run_path(executable)])]
        if ros_args:
            argv += ["--ros-args", *ros_args]
        process = NodeProcess(executable, argv, tmp_path)
        started.append(process)
        if wait:
            wanted = (node_name or executable, namespace)
            wait_until(lambda: wanted in ros.get_node_names_and_namespaces(), GRAPH_TIMEOUT_S,
                       f"node {wanted} on the graph", spin_node=ros, process=process)
        return process

    yield start
    for process in started:
        process.stop()
