"""Harness for tests against real nodes: each node is a separate process found through the ament index the way
`ros2 run` finds it, waited for on the ROS graph, and stopped by its PID whatever the test's outcome."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

from mav_explore_cli.processes import NodeProcess, ros2_run_path  # noqa: F401  (tests import it from here)

# DDS stays on this machine, in a domain of this test run's own (unless the caller chose one).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

REPO = Path(__file__).resolve().parents[1]
MAPS = REPO.parent / "shared" / "maps"
GRAPH_TIMEOUT_S = 30.0


def wait_until(condition, timeout: float, what: str, spin_node, process: NodeProcess | None = None):
    """Spin `spin_node` until `condition()` is truthy; fail naming `what` after `timeout` seconds."""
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
        rclpy.spin_once(spin_node, timeout_sec=0.05)


def publish_until(publisher, message, condition, timeout: float, what: str, spin_node, every_s: float = 1.0):
    """Publish `message` every `every_s` until `condition()`. Matching is one-sided for a while: this side may see
    the peer's subscription before the peer has matched this publisher, and a sample sent then never reaches it
    (the suite's round trips failed that way when discovery was slow)."""
    deadline = time.monotonic() + timeout
    while True:
        publisher.publish(message)
        try:
            return wait_until(condition, min(every_s, max(deadline - time.monotonic(), 0.0)), what, spin_node)
        except AssertionError:
            if time.monotonic() >= deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None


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
        if command is None:
            process = NodeProcess.ros2_run(executable, ros_args, tmp_path, prefix)
        else:
            process = NodeProcess(executable, [*command, *(["--ros-args", *ros_args] if ros_args else [])], tmp_path)
        started.append(process)
        if wait:
            wanted = (node_name or executable, namespace)
            wait_until(lambda: wanted in ros.get_node_names_and_namespaces(), GRAPH_TIMEOUT_S,
                       f"node {wanted} on the graph", spin_node=ros, process=process)
        return process

    yield start
    for process in started:
        process.stop()


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch on one thread for a module's tests: tiny networks, where threads cost more than they give, and results
    that stay reproducible."""
    import torch  # only the modules that ask for this fixture pay for torch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def pytest_collection_modifyitems(items):
    """The multi-host test runs last: after it, exchanges of this process's DDS participant with later tests'
    nodes were lost in the suite (a mapper's step results, an echo peer's messages; reproduced, cause not found:
    the veth pair is made inside its namespaces, which did not cure it). Nothing runs after it to be disturbed."""
    items.sort(key=lambda item: item.nodeid.startswith("test/test_multi_host.py"))
