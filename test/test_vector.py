"""Vector environments over ROS: each environment its own mapper, forked workers that work, and no worker left
behind when the parent dies."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest

import mav_explore_rl  # noqa: F401  (registers MavExplore-v0)
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.vector import ros_vector_env

UP, DOWN = 0, 1
NAMESPACES = ["/uav1", "/uav2"]


@pytest.fixture
def two_mappers(start_node):
    for namespace in NAMESPACES:
        start_node("mapper_node", ["-r", f"__ns:={namespace}", "-p", "world:=rooms:seed=1"], namespace=namespace)


def test_an_async_vector_env_of_two_drives_two_mappers_with_forked_workers(two_mappers):
    vec = ros_vector_env(NAMESPACES, world="rooms:seed=1", timeout=30.0)
    try:
        _, infos = vec.reset(seed=3)
        start = infos["pose"].copy()
        for _ in range(3):
            _, _, _, _, infos = vec.step(np.array([UP, DOWN]))
        moved = infos["pose"][:, 1] - start[:, 1]
        assert not (infos["collision"].all()), "both robots were blocked: the test proves nothing"
        assert (infos["pose"][0] != infos["pose"][1]).any(), "both environments report the same robot"
        assert moved[0] >= 0.0 >= moved[1] and moved[0] != moved[1]
    finally:
        vec.close()


def test_make_vec_over_ros_builds_without_connecting_and_two_envs_on_one_mapper_are_refused(two_mappers):
    vec = gym.make_vec("MavExplore-v0", num_envs=2, vectorization_mode="async", transport="ros",
                       namespace="/uav1", world="rooms:seed=1")  # used to hang here (rclpy made before the fork)
    vec.close()
    first = MavExploreEnv(transport="ros", namespace="/uav1", world="rooms:seed=1", timeout=30.0)
    second = MavExploreEnv(transport="ros", namespace="/uav1", world="rooms:seed=1", timeout=30.0)
    try:
        first.reset(seed=1)
        second.reset(seed=1)
        with pytest.raises(ValueError, match="another client has reset this mapper"):
            first.step(UP)
    finally:
        first.close()
        second.close()
    with pytest.raises(ValueError, match="distinct"):
        ros_vector_env(["/uav1", "/uav1"])


PARENT = """
import sys
from mav_explore_rl.vector import ros_vector_env
vec = ros_vector_env(sys.argv[1:], world="rooms:seed=1", timeout=30.0)
vec.reset(seed=0)
print(" ".join(str(p.pid) for p in vec.processes), flush=True)
sys.stdin.read()  # until killed
"""


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


def test_killing_the_parent_leaves_no_worker_behind(two_mappers):
    parent = subprocess.Popen([sys.executable, "-c", PARENT, *NAMESPACES], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        workers = [int(pid) for pid in parent.stdout.readline().split()]
        assert len(workers) == 2 and all(alive(pid) for pid in workers)
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    deadline = time.monotonic() + 20.0
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)  # polling a process table with a deadline; there is no event to wait on
    left = [pid for pid in workers if alive(pid)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)  # our own test's workers: do not leave them running
    assert not left, f"workers {left} outlived their parent"
