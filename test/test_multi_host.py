"""The learner graph across hosts (Ape-X on DDS): two network namespaces joined by a veth pair of the test's own
stand for two machines, the learner (trainer_node) on one, an actor host (mapper_node, env_node, policy_server_node)
on the other. Discovery is the ROS 2 Jazzy way across machines: ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET with
ROS_STATIC_PEERS naming the other side's address, and Fast DDS on UDP only, as between real hosts (no shared
memory). No packet leaves the two namespaces. The test process's own probe node is outside them: what crosses is
read from the nodes' logs."""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess

import pytest

from conftest import NodeProcess, ros2_run_path, wait_until
from mav_explore_cli.processes import stop_all

TIMEOUT_S = 180.0  # torch imports and DDS discovery on a loaded 2-core VM
SMALL_ARGS = ["-p", "hidden:=16", "-p", "pool:=8", "-p", "buffer_size:=1000", "-p", "learning_starts:=50", "-p",
              "batch_size:=8", "-p", "target_update:=200", "-p", "publish_every:=5"]
ACTOR_ARGS = ["-p", "policy:=server", "-p", "send_transitions:=true", "-p", "transition_batch:=16", "-p",
              "world:=rooms:seed=2", "-p", "wait_for_mapper:=true", "-p", "actor_id:=1", "-p", "actor_index:=0",
              "-p", "actors:=1"]
TRAINER_WEIGHTS = re.compile(r"weights version \d+: (\d+) steps")  # trainer_node: the steps it has learned from
SERVED_WEIGHTS = re.compile(r"serving weights version \d+ \(trained (\d+) steps\)")  # policy_server_node


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def netns_available() -> str:
    """Why network namespaces cannot be made here, or '' when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if subprocess.run(["ip", "netns", "list"], capture_output=True, timeout=10).returncode != 0:
        return "`ip netns` is not available"
    return ""


class Host:
    """A network namespace standing for one machine: loopback and its end of the veth pair up, its own address."""

    def __init__(self, name: str, link: str, address: str, peer: str):
        self.name, self.link, self.address, self.peer = name, link, address, peer

    def up(self) -> None:
        ip("-n", self.name, "addr", "add", f"{self.address}/24", "dev", self.link)
        ip("-n", self.name, "link", "set", "lo", "up")
        ip("-n", self.name, "link", "set", self.link, "up")

    def run(self, executable: str, ros_args: list[str], log_dir) -> NodeProcess:
        """A node on this host (`ip netns exec` executes it in place: its PID is the node's)."""
        dds = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": self.peer,
               "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
        return NodeProcess(f"{self.name}-{executable}", ["ip", "netns", "exec", self.name,
                                                        ros2_run_path(executable), "--ros-args", *ros_args],
                           log_dir, env=dds)


@pytest.fixture
def two_hosts():
    """(learner, actor host) joined by a veth pair on 10.231.87.0/24; both namespaces deleted afterwards."""
    reason = netns_available()
    if reason:
        pytest.skip(reason)
    tag = os.getpid() % 100_000
    learner = Host(f"mav-learner-{tag}", f"mavl{tag}", "10.231.87.1", "10.231.87.2")
    actors = Host(f"mav-actors-{tag}", f"mava{tag}", "10.231.87.2", "10.231.87.1")
    made = []
    try:
        for host in (learner, actors):
            ip("netns", "add", host.name)
            made.append(host.name)
        # The pair is made inside the namespaces: an interface that appears on this machine's own network, even
        # for a moment, changes the interfaces the test process's DDS participant knows (its later exchanges with
        # other tests' nodes then failed in the suite).
        ip("link", "add", learner.link, "netns", learner.name, "type", "veth", "peer", "name", actors.link,
           "netns", actors.name)
        learner.up()
        actors.up()
        yield learner, actors
    finally:
        for name in made:  # the veth pair goes with its namespaces
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


def logged_steps(process: NodeProcess, pattern: re.Pattern, since: int = 0) -> list[int]:
    """The steps of `pattern`'s lines in the process's log, from character `since` on."""
    return [int(m.group(1)) for m in pattern.finditer(process.output()[since:])]


def test_transitions_and_weights_cross_hosts_through_actor_and_learner_restarts(tmp_path, ros, two_hosts):
    """Transitions cross from the actor host to the learner and its weights back to the actor host's policy
    server; an actor killed (SIGKILL) and restarted is taken up again while the learner keeps going; a learner
    stopped and restarted makes the actor resume, and the new learner's weights reach the server. No batch is lost."""
    learner, actors = two_hosts
    processes: list[NodeProcess] = []

    def start(host: Host, executable: str, ros_args: list[str] = ()) -> NodeProcess:
        processes.append(host.run(executable, list(ros_args), tmp_path))
        return processes[-1]

    def wait_for_steps(process: NodeProcess, pattern: re.Pattern, beyond: int, what: str, since: int = 0):
        wait_until(lambda: any(s > beyond for s in logged_steps(process, pattern, since)), TIMEOUT_S, what,
                   spin_node=ros, process=process)

    try:
        start(actors, "mapper_node", ["-p", "world:=rooms:seed=2"])
        server = start(actors, "policy_server_node", ["-p", "checkpoint:=none"])
        actor = start(actors, "env_node", ACTOR_ARGS)
        trainer = start(learner, "trainer_node", [*SMALL_ARGS, "-p", f"output:={tmp_path / 'run1'}"])
        wait_for_steps(trainer, TRAINER_WEIGHTS, 150, "the learner learning from the other host's actor")
        wait_for_steps(server, SERVED_WEIGHTS, 0, "trained weights served on the actor host")
        assert "actor 0 of 1 on the exploration ladder: epsilon 0.40000" in actor.output(), actor.output()[-3000:]

        actor.proc.send_signal(signal.SIGKILL)  # an actor dies ...
        actor.proc.wait(timeout=10)
        learned = max(logged_steps(trainer, TRAINER_WEIGHTS))
        processes.remove(actor)
        actor = start(actors, "env_node", ACTOR_ARGS)  # ... and comes back: the learner takes it up again
        wait_for_steps(trainer, TRAINER_WEIGHTS, learned + 100, "the learner learning from the restarted actor")
        assert trainer.proc.poll() is None, trainer.output()[-3000:]

        assert trainer.stop(signal.SIGINT, timeout=10.0) <= 10.0 and trainer.proc.returncode == 0, trainer.output()
        processes.remove(trainer)
        assert "batches lost" not in trainer.output(), trainer.output()[-3000:]
        served_before = len(server.output())
        trainer = start(learner, "trainer_node", [*SMALL_ARGS, "-p", f"output:={tmp_path / 'run2'}"])
        wait_for_steps(trainer, TRAINER_WEIGHTS, 100, "the restarted learner learning from the waiting actor")
        wait_for_steps(server, SERVED_WEIGHTS, 0, "the restarted learner's trained weights on the actor host",
                       since=served_before)
        assert actor.proc.poll() is None, actor.output()[-3000:]
        assert "batches lost" not in trainer.output(), trainer.output()[-3000:]
    finally:
        stop_all(processes, signal.SIGINT, timeout=10.0)
