"""Vector environments over ROS: one MavExplore-v0 per mapper_node, each mapper in a namespace of its own.

`gym.make_vec` gives every copy the same keyword arguments, so its environments would all drive one mapper (the
environment refuses that); this gives environment i the namespace namespaces[i]:

    vec = ros_vector_env(["/uav1", "/uav2"], world="rooms")   # mapper_node --ros-args -r __ns:=/uav1, /uav2

Each environment connects to ROS in its own worker, at its first reset, so building the vector environment in
a plain script and forking its workers (Gymnasium's default start method) works. DDS does not survive a fork
of a process that already runs rclpy (a node, or a test harness): there the workers are started by a fork
server instead, a fresh interpreter that never ran rclpy. A worker whose parent dies sees its command pipe close
and exits.
"""
from __future__ import annotations

import sys
from functools import partial

import gymnasium as gym

from mav_explore_rl.env import MavExploreEnv


def ros_vector_env(namespaces: list[str], vectorization_mode: str = "async", **env_kwargs) -> gym.vector.VectorEnv:
    """A vector of MavExplore-v0 environments over ROS, environment i driving the mapper in namespaces[i]."""
    if len(set(namespaces)) != len(namespaces) or not namespaces:
        raise ValueError(f"one distinct mapper namespace per environment, got {list(namespaces)}")
    factories = [partial(MavExploreEnv, transport="ros", namespace=namespace, **env_kwargs)
                 for namespace in namespaces]
    if vectorization_mode == "async":
        return gym.vector.AsyncVectorEnv(factories, context="forkserver" if _rclpy_running() else None)
    if vectorization_mode == "sync":
        return gym.vector.SyncVectorEnv(factories)
    raise ValueError(f"unknown vectorization_mode '{vectorization_mode}' (async or sync)")


def _rclpy_running() -> bool:
    return "rclpy" in sys.modules and sys.modules["rclpy"].ok()
