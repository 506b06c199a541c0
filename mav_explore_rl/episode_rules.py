"""The reward and the endings of an episode, step by step (EnvConfig's rules): what the environment applies, and
what the offline reader applies again to recorded missions."""
from __future__ import annotations

from mav_explore_mapper.commands import StepOutput
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.shaping import frontier_distance


def step_reward(config: EnvConfig, new_voxels: int, collision: bool, idle_steps: int) -> float:
    """The reward of one step; `idle_steps` counts this step if it discovered nothing."""
    reward = config.collision_reward if collision else new_voxels / config.reward_scale
    if idle_steps == 0:
        return reward
    return reward - config.idle_penalty * (idle_steps if config.idle_penalty_grows else 1)


class EpisodeRules:
    """The thesis' reward and endings, step by step: what the environment applies, and what the offline reader
    applies again to recorded missions."""

    def __init__(self, config: EnvConfig):
        self.config = config
        self.reset()

    def reset(self, output: StepOutput | None = None) -> None:
        """A new episode; `output`, its first answer, is needed for the frontier shaping only."""
        self.steps = self.idle_steps = self.collisions_in_a_row = 0
        self.frontier_distance = self._frontier_distance(output)

    def _frontier_distance(self, output: StepOutput | None) -> float:
        if not self.config.frontier_shaping or output is None:
            return 0.0
        return frontier_distance(output, self.config.shield_clearance)

    def handed_over(self, steps: int, output: StepOutput | None = None) -> None:
        """`steps` flown by the global planner, ending at answer `output`: they count toward the budget; the
        robot is no longer stuck; the shaping goes on from where they ended (the planner's way is not the
        policy's)."""
        self.steps += steps
        self.idle_steps = self.collisions_in_a_row = 0
        self.frontier_distance = self._frontier_distance(output)

    def step(self, new_voxels: int, collision: bool, output: StepOutput | None = None) -> tuple[float, bool, bool]:
        """(reward, terminated, truncated) of one step; `output`, its (last) answer, for the frontier shaping."""
        self.steps += 1
        self.idle_steps = 0 if new_voxels > 0 else self.idle_steps + 1
        self.collisions_in_a_row = self.collisions_in_a_row + 1 if collision else 0
        reward = step_reward(self.config, new_voxels, collision, self.idle_steps)
        if self.config.frontier_shaping:
            distance, self.frontier_distance = self.frontier_distance, self._frontier_distance(output)
            reward += self.config.frontier_shaping * (distance - self.frontier_distance)
        limit = (self.idle_steps >= self.config.max_idle_steps
                 or self.collisions_in_a_row > self.config.max_consecutive_collisions)
        terminated = limit and self.config.limits_terminate
        return reward, terminated, not terminated and (limit or self.steps >= self.config.max_episode_steps)
