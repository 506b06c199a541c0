"""Starting project nodes as separate processes, found the way `ros2 run` finds them, and stopping them by PID."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import rclpy
from rclpy.node import Node

from mav_explore_bag.interface import is_recording
from mav_explore_mapper.client import MapperClient

PACKAGE = "mav_explore"


def ros2_run_path(executable: str, package: str = PACKAGE) -> str:
    """What `ros2 run <package> <executable>` executes: <prefix>/lib/<package>/<executable> of the ament index."""
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    from ament_index_python.packages import get_package_prefix
    path = Path(get_package_prefix(package)) / "lib" / package / executable
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise FileNotFoundError(f"no executable '{executable}' in package '{package}' ({path})")
    return str(path)


class NodeProcess:
    """A command in its own process, its output kept in a log file for error messages and, with `echo`, handed
    line by line to `echo` as well (a launcher prefixing every node's lines)."""

    def __init__(self, name: str, command: list[str], log_dir: Path, env: dict | None = None,
                 echo: Callable[[str], None] | None = None):
        self.name = name
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log = log_dir / f"{name.replace('/', '_')}-{time.monotonic_ns()}.log"
        env = {**os.environ, **(env or {})}
        self._relay = None
        if echo is None:
            with open(self.log, "wb") as out:
                self.proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                             env=env)
        else:
            # Unbuffered, so that a line reaches the screen when the node prints it, not when a buffer fills.
            self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, env={**env, "PYTHONUNBUFFERED": "1"})
            self._relay = threading.Thread(target=self._relay_lines, args=(open(self.log, "wb"), echo), daemon=True)
            self._relay.start()

    def _relay_lines(self, log, echo: Callable[[str], None]) -> None:
        with log as out:
            for line in self.proc.stdout:
                out.write(line)
                out.flush()
                echo(line.decode(errors="replace").rstrip("\r\n"))

    @classmethod
    def ros2_run(cls, executable: str, ros_args: list[str] = (), log_dir: Path = Path("/tmp"),
                 prefix: list[str] = ()) -> "NodeProcess":
        command = [*prefix, ros2_run_path(executable)]
        if ros_args:
            command += ["--ros-args", *ros_args]
        return cls(executable, command, log_dir)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 3.0) -> float:
        """Signal the process by its PID (SIGINT by default) and wait; kill it after `timeout`.

        Returns the seconds it took to exit (inf when it had to be killed)."""
        if self.proc.poll() is not None:
            return 0.0
        start = time.monotonic()
        killed = stop_all([self], sig, timeout)
        return float("inf") if killed else time.monotonic() - start

    def wait_output(self) -> None:
        """Once the process has exited: wait until its last lines are logged (and echoed)."""
        if self._relay is not None:
            self._relay.join(timeout=5.0)


def stop_all(processes: list[NodeProcess], sig: int = signal.SIGINT, timeout: float = 2.0) -> list[NodeProcess]:
    """Signal every process still running at once (by PID), give them `timeout` seconds together, kill the rest.
    Returns the processes that had to be killed."""
    running = [process for process in processes if process.proc.poll() is None]
    for process in running:
        process.proc.send_signal(sig)
    deadline = time.monotonic() + timeout
    killed = []
    for process in running:
        try:
            process.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            process.proc.kill()
            killed.append(process)
    for process in running:
        process.proc.wait()
        process.wait_output()
    return killed


@contextmanager
def mapper_session(name: str, log_dir: Path, mapper_args: list[str], recorder_args: list[str] | None = None,
                   recorded_topics: tuple[str, ...] = (), timeout: float = 30.0):
    """A mapper_node (after a recorder_node, when `recorder_args` is given, so that the bag starts whole) in
    processes of their own, and this process's rclpy node `name` with a MapperClient of that mapper, ready (and
    the recorder subscribed to `recorded_topics`). Yields (node, client); the processes are stopped by PID and
    rclpy shut down whatever happens."""
    started = []
    try:
        if recorder_args is not None:
            started.append(NodeProcess.ros2_run("recorder_node", recorder_args, log_dir))
        started.append(NodeProcess.ros2_run("mapper_node", mapper_args, log_dir))
        rclpy.init()
        node = Node(name)
        try:
            client = MapperClient(node, timeout=timeout)
            client.wait_ready()
            if recorded_topics:
                client.spin_until(lambda: is_recording(node, recorded_topics), "recorder_node's subscriptions",
                                  timeout)
            yield node, client
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    finally:
        for process in started:
            process.stop(timeout=10.0)
