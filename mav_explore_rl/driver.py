"""A mapper driven by the policy server (policy_server_node's drive:=true): each step result answers the command
before it and yields the next command."""
from __future__ import annotations

from mav_explore_rl.checkpoints import PolicyError
from mav_explore_rl.policy_server import Answer, PolicyServer
from mav_explore_rl.transitions import EPISODE_START


class Driver:
    """Drives a mapper from its step results: each result answers the command before it (or starts an episode:
    step id 0 or a new episode id) and yields the next command. A result that comes before any weights is kept
    and answered by `retry` once weights arrive."""

    ACTOR = -1  # the driver's frame stack, apart from any requesting actor's

    def __init__(self, server: PolicyServer):
        self.server = server
        self._episode: int | None = None
        self._last_action = EPISODE_START
        self._awaited: int | None = None  # step id of the command sent last
        self._unanswered: tuple | None = None  # (observation, last action, collision, step id) without weights

    def on_result(self, episode_id: int, step_id: int, esdf, occupancy, width: int, height: int,
                  max_distance: float, collision: bool, error: str, origin: tuple[float, float] | None = None,
                  resolution: float = 0.0) -> tuple[tuple[int, int] | None, Answer | None]:
        """((step id, action) of the next command, or None; the answer, or None for a result not meant for this
        driver: one that answers somebody else's command). `origin`, `resolution`: the submap's (observe)."""
        new_episode = episode_id != self._episode or step_id == 0
        if not new_episode and step_id != self._awaited:
            return None, None
        if error:
            return None, self.server.answer_error(PolicyError(f"the mapper refused command {step_id}: {error}"))
        if new_episode:
            self._episode, self._last_action = episode_id, EPISODE_START
        try:
            observation = self.server.observe(self.ACTOR, esdf, occupancy, width, height, max_distance,
                                              self._last_action, collision and not new_episode, origin, resolution)
        except PolicyError as exc:
            return None, self.server.answer_error(exc)
        self._unanswered = (observation, self._last_action, collision and not new_episode, step_id)
        return self.retry()

    def retry(self) -> tuple[tuple[int, int] | None, Answer | None]:
        """Answer the result kept for lack of weights, if any (see on_result)."""
        if self._unanswered is None:
            return None, None
        observation, last_action, collision, step_id = self._unanswered
        answer = self.server.act(observation, last_action, collision)
        if answer.error:
            return None, answer
        self._unanswered = None
        self._last_action, self._awaited = answer.action, step_id + 1
        return (step_id + 1, answer.action), answer
