"""A mission on a running mapper_node: the mapper as a mission's IO, simulated (RosMissionIO: a mission resets
it) or live (LiveMissionIO: another stack's robot flies the mapper's goals), and the dqn agent through
policy_server_node's `get_action` (ServerAgent)."""
from __future__ import annotations

from mav_explore_msgs.srv import GetAction
from std_msgs.msg import Header

from mav_explore_mapper.commands import move_length
from mav_explore_mapper.interface import FRAME_ID
from mav_explore_mapper.ros_messages import local_map_message, step_output_from_message
from mav_explore_missions.agents import DQN_MOVE_M, MissionMoves
from mav_explore_missions.mission import FlownMove, SubmapMosaic
from mav_explore_planning.lattice import Move
from mav_explore_planning.shield import mask_bits

SERVER_STARTUP_S = 60.0  # how long a mission's first get_action waits for policy_server_node


class ServerAgent:
    """The dqn agent through policy_server_node: each answer's submap goes to `get_action` (the server keeps this
    actor's frame stack) with the moves the mission allows (MissionMoves: the server does not know the robot's
    poses, so `no_revisit_steps` is this node's parameter), the answer's action is the move."""
    name = "dqn"

    def __init__(self, transport, service: str, actor_id: int, no_revisit_steps: int = 0):
        self.transport, self.service, self.actor_id = transport, service, actor_id
        self.stopped = ""
        self._asked = False
        self.moves = MissionMoves(no_revisit_steps)

    def observe(self, output, move: Move | None) -> None:
        self._output, self._move = output, move
        self._allowed = self.moves.observe(output, move)

    def act(self, known_map, position) -> Move:
        request = GetAction.Request(actor_id=self.actor_id, last_action=-1 if self._move is None else self._move.action,
                                    collision=bool(self._output.collision) and self._move is not None,
                                    allowed_moves=mask_bits(self._allowed))
        request.submap = local_map_message(self._output, Header(frame_id=FRAME_ID))
        # The first request waits longer: a policy server started beside this node may still be loading torch.
        response = self.transport.call(GetAction, self.service, request,
                                       None if self._asked else SERVER_STARTUP_S)
        self._asked = True
        if response.error:
            raise ValueError(f"policy server '{self.service}': {response.error}")
        return Move(int(response.action), DQN_MOVE_M)


class RosMissionIO:
    """mapper_node as a mission's mapper: its answers over ROS, its known map from their submaps."""

    def __init__(self, transport, resolution: float):
        self.transport, self.mosaic = transport, SubmapMosaic(resolution)

    def start(self):
        first = self.transport.reset(-1, "")  # a new episode of the mapper's world, its next seed
        self.mosaic.paste(first)
        return first

    def step(self, action: int, magnitude: float):
        output = self.transport.step(action, magnitude)
        self.mosaic.paste(output)
        return output

    def known_map(self):
        return self.mosaic.known_map()


class LiveMissionIO(RosMissionIO):
    """mapper_node in live mode: there is no reset (the mission starts from the mapper's newest answer, one per
    scan), and a move is a goal the robot's own controller flies. The mapper answers every scan with the step id
    of the last command, until the move is over (mission.FlownMove: within GOAL_TOLERANCE_M of its goal, or
    stopped short for `settle_scans` answers)."""

    GOAL_TOLERANCE_M = 0.05

    def __init__(self, transport, resolution: float, settle_scans: int):
        super().__init__(transport, resolution)
        self.settle_scans = settle_scans

    def start(self):
        client = self.transport.connect()
        client.wait_ready()
        newest = client.newest_result()
        client.next_step_id = int(newest.step_id) + 1
        first = step_output_from_message(newest)
        self.mosaic.paste(first)
        self._position = first.pose[:2]
        return first

    def step(self, action: int, magnitude: float):
        client = self.transport.connect()
        # The mapper's goal is its pose when the command arrives plus the move: the newest pose it answered with.
        move = FlownMove(self._position, action, move_length(self.transport.config, action, magnitude),
                         self.GOAL_TOLERANCE_M, self.settle_scans)
        step_id = client.send(action, magnitude)
        while True:
            output = step_output_from_message(client.wait_result(step_id))
            self.mosaic.paste(output)
            self._position = output.pose[:2]
            answer = move.report(output)
            if answer is not None:
                return answer
