"""Offline data: recorded missions turned back into episodes as MavExplore-v0 defines them, so that a learner
can be fed from bags.

A mission is the `step_result` and `action` topics of one mapper (under its namespace). Results are taken in the
order the mapper published them; actions are paired with them by step id, whatever the order in which the
recorder received the two topics (an action may be recorded after its answer). The action of a step is the one
that was sent, never guessed: a step whose action was not recorded is reported in the problems, naming the step
and its episode, and its episode is cut there (the steps before it are kept).

Episodes. An episode is the results of one episode id from a step-0 answer on: a reset's answer in simulation,
the scans integrated before the first command in live mode (the last of them is the first observation; live mode
has no reset, so an episode is the whole recording of one episode id). A step-0 answer after steps starts a new
episode (a reset, or a restarted mapper); results recorded from the middle of an episode are skipped.

Steps. The step of a command is every result that carries its step id: one in simulation, one per integrated
scan in live mode. Their new voxels are summed, the step is a collision if any of them was, and its observation
and coverage are the last result's. Refusals (results with an error) are no steps: they only use up the recorded
command they answer, so that a later episode's step of the same id gets its own; a command that was never
answered is no step either. The environment's preprocessing, frame stacking, reward and endings are applied
again; an episode ends where the environment would have ended it.

Step ids start again at 1 in every episode of a simulated mission, and an ActionCommand carries no episode id:
the n-th recorded command of a step id goes with the n-th episode that answered (or refused) that step id.
"""
from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mav_explore_bag.definitions import import_message_type
from mav_explore_bag.reader import BagReader
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.interface import ACTION_TOPIC, STEP_RESULT_TOPIC
from mav_explore_mapper.ros_messages import step_output_from_message
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.episode_rules import EpisodeRules
from mav_explore_rl.preprocessing import DenoiseFn, ObservationStack
from mav_explore_ros.names import absolute


@dataclass
class Episode:
    episode_id: int
    observations: np.ndarray  # (steps + 1, channels * frames, H, W) uint8
    actions: np.ndarray  # (steps,) int64
    rewards: np.ndarray  # (steps,) float32
    coverage: np.ndarray  # (steps + 1,); NaN in live mode
    terminated: bool
    truncated: bool


def _runs(results: list) -> list[tuple[int, list]]:
    """The results split into runs of one episode: (episode id, its results in order, refusals included)."""
    runs: list[tuple[int, list]] = []
    stepped = False  # whether the current run has answered a step
    for result in results:
        if result.error and result.step_id == 0:
            continue  # a command refused for its step id 0: it answers no step
        restart = not result.error and result.step_id == 0 and stepped  # a reset, or a restarted mapper
        if not runs or result.episode_id != runs[-1][0] or restart:
            runs.append((int(result.episode_id), []))
            stepped = False
        runs[-1][1].append(result)
        stepped = stepped or (not result.error and result.step_id != 0)
    return runs


def _actions_of_run(run: list, recorded: dict[int, deque]) -> dict[int, int | None]:
    """The action of each answered step id of a run, taken from the recorded commands of that id (used up in the
    order they were recorded: those this run refused, then the one it answered); None where none is left."""
    refused_before: dict[int, int] = defaultdict(int)  # refusals of a step id before its first answer
    refused: dict[int, int] = defaultdict(int)
    answered: dict[int, None] = {}
    for result in run:
        step = int(result.step_id)
        if result.error:
            refused[step] += 1
            if step not in answered:
                refused_before[step] += 1
        elif step != 0:
            answered.setdefault(step)
    actions: dict[int, int | None] = {}
    for step in {**answered, **refused}:
        queue = recorded.get(step, deque())
        taken = [queue.popleft() for _ in range(min(len(queue), refused[step] + (step in answered)))]
        if step in answered:
            actions[step] = taken[min(refused_before[step], len(taken) - 1)] if taken else None
    return actions


def episodes_from_bag(path: str | Path, namespace: str = "", config: EnvConfig | None = None,
                      mapper_config: MapperConfig | None = None,
                      denoiser: DenoiseFn | None = None) -> tuple[list[Episode], list[str]]:
    """The episodes of a bag, and its problems: the reader's (a damaged bag gives the episodes before the
    damage) and every step without a recorded action (its episode is cut there)."""
    from rclpy.serialization import deserialize_message
    config, mapper_config = config or EnvConfig(), mapper_config or MapperConfig()
    result_topic, action_topic = absolute(namespace, STEP_RESULT_TOPIC), absolute(namespace, ACTION_TOPIC)
    result_type = import_message_type("mav_explore_msgs/msg/StepResult")
    action_type = import_message_type("mav_explore_msgs/msg/ActionCommand")
    reader = BagReader(path)
    results, recorded = [], defaultdict(deque)
    for message in reader.messages({result_topic, action_topic}):
        if message.topic == result_topic:
            results.append(deserialize_message(message.data, result_type))
        else:
            command = deserialize_message(message.data, action_type)
            recorded[int(command.step_id)].append(int(command.action))
    problems = list(reader.problems)
    episodes: list[Episode] = []
    rules = EpisodeRules(config)

    def submap(output) -> tuple:
        return (output.esdf, output.occupancy, mapper_config.esdf_max_distance, output.submap_origin,
                output.resolution)

    for episode_id, run in _runs(results):
        actions = _actions_of_run(run, recorded)  # for every run, so that later runs get their own commands
        steps: dict[int, list] = {}  # step id -> its answers, in the order of the steps
        for result in run:
            if not result.error:
                steps.setdefault(int(result.step_id), []).append(result)
        if 0 not in steps:
            continue  # recorded from the middle of an episode: its first observation is missing
        output = step_output_from_message(steps.pop(0)[-1])
        stack = ObservationStack(config.frames, output.esdf.shape[0], config.trail_steps, config.wall_threshold,
                                 denoiser)
        rules.reset(output)
        observations, taken, rewards, coverage = [stack.reset(*submap(output))], [], [], [output.coverage]
        terminated = truncated = False
        for step, answers in steps.items():
            if actions[step] is None:
                problems.append(f"episode {episode_id}: step {step} has no recorded action on '{action_topic}': "
                                f"the episode is cut before it")
                break
            output = step_output_from_message(answers[-1])
            reward, terminated, truncated = rules.step(sum(int(a.new_voxels) for a in answers),
                                                       any(a.collision for a in answers), output)
            observations.append(stack.push(*submap(output)))
            taken.append(actions[step])
            rewards.append(reward)
            coverage.append(output.coverage)
            if terminated or truncated:
                break  # what follows in this episode id came after the environment had ended it
        if taken:
            episodes.append(Episode(episode_id, np.stack(observations), np.array(taken, dtype=np.int64),
                                    np.array(rewards, dtype=np.float32), np.array(coverage), terminated,
                                    truncated))
    return episodes, problems
