"""The environment's mapper over ROS: a running mapper_node, stepped lockstep by step id (transports.py has the
in-process one; both answer with the mapper core's StepOutput)."""
from __future__ import annotations

import os

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from mav_explore_mapper.client import MapperClient, MapperUnavailable
from mav_explore_mapper.commands import CommandError, StepOutput
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.ros_messages import step_output_from_message
from mav_explore_mapper.transports import check_submap


class RosTransport:
    """A mapper_node over its `action` / `step_result` topics and `reset` service, lockstep by step id.

    It runs in an rclpy context of its own (no signal handlers taken from the application), so it works beside
    any node of the caller's. That context is made at the first reset, not when the environment is built: a
    vector environment builds one in its parent process to read the spaces and then forks its workers, and DDS
    does not survive a fork. Failures raise MapperUnavailable or ValueError naming the topic or service. Two
    environments on one mapper would read each other's answers: an answer from another episode than the one this
    environment started is refused, naming the likely cause.
    """

    def __init__(self, namespace: str = "", timeout: float = 10.0, mapper_config: MapperConfig | None = None):
        """`mapper_config`: the submaps the environment expects (resolution, size, truncation); the node's own
        parameters must match, or every answer is refused."""
        self.config = mapper_config or MapperConfig()
        self.namespace, self.timeout = namespace, timeout
        self.cancelled = lambda: False  # a node shutting down sets this, so that no wait outlives it
        self._context = None
        self.client = None
        self._episode_id: int | None = None
        self._services: dict = {}

    def connect(self):
        """The MapperClient of this transport's own context (made at the first call)."""
        if self._context is None:
            self._context = rclpy.Context()
            rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
            self._node = rclpy.create_node(f"mav_explore_env_{os.getpid()}_{id(self):x}", context=self._context)
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
            self.client = MapperClient(self._node, self.namespace, self.timeout, self._executor)
            self.client.cancelled = lambda: self.cancelled()
        return self.client

    def reset(self, seed: int, world: str) -> StepOutput:
        client = self.connect()
        response = client.reset(seed=seed, world=world)
        if not response.success:
            raise ValueError(f"service '{client.reset_service}' refused the reset: {response.message}")
        self._episode_id = response.initial.episode_id
        return self._checked(response.initial, step_output_from_message, f"service '{client.reset_service}'")

    def step(self, action: int, magnitude: float = 0.0) -> StepOutput:
        if self.client is None:
            raise CommandError("no episode: call reset first")
        result = self.client.step(action, magnitude)
        if result.episode_id != self._episode_id:
            raise ValueError(f"answer on topic '{self.client.result_topic}' is of episode {result.episode_id}, this "
                             f"environment runs episode {self._episode_id}: another client has reset this mapper "
                             "(give each environment a mapper of its own: a namespace each, see ros_vector_env)")
        if result.error:
            raise CommandError(result.error)
        return self._checked(result, step_output_from_message, f"topic '{self.client.result_topic}'")

    def call(self, service_type, name: str, request, timeout: float | None = None):
        """A service call from this transport's own context (its node spins while it waits): the answer, or
        MapperUnavailable naming the service."""
        client = self.connect()
        if name not in self._services:
            self._services[name] = self._node.create_client(service_type, name)
        service = self._services[name]
        client.spin_until(service.service_is_ready, f"service '{name}'", timeout)
        future = service.call_async(request)
        try:
            client.spin_until(future.done, f"service '{name}'", timeout)
        except MapperUnavailable:
            service.remove_pending_request(future)
            raise
        return future.result()

    def _checked(self, message, convert, where: str) -> StepOutput:
        try:
            output = convert(message)
        except ValueError as exc:
            raise ValueError(f"malformed answer on {where}: {exc}") from exc
        return check_submap(output, self.config, where)

    def close(self) -> None:
        if self._context is None:
            return
        for service in self._services.values():
            self._node.destroy_client(service)
        self._services.clear()
        self.client.close()
        self._executor.shutdown()
        self._node.destroy_node()
        self._context.try_shutdown()
        self._context = None
