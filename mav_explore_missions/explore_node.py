"""explore_node: whole exploration missions over ROS, as a ROS action (`explore`, mav_explore_msgs/Explore), the
way Nav2 serves long-running tasks: other stacks start one with budgets and a global planner, watch its feedback
(coverage, steps, distance, planner calls, state) and cancel it (the robot stops where it is); the service
`pause_exploration` (std_srvs/SetBool) pauses a mission and resumes it.

It drives a mapper_node (mode:=sim: simulated, each mission starts a new episode of it; mode:=live: the mapper
integrates another stack's scans and odometry and turns each move into a `goal` the robot flies, see
LiveMissionIO) over the mapper's `action` / `step_result` topics, from its own rclpy context like env_node, with a local agent — `dqn` (policy_server_node's
`get_action`, given each answer's LocalMap), `frontier` or `random` — and the global planner of
mav_explore_planning when the agent is stuck. It keeps the mapper's known map from the submaps of the answers
(mission.SubmapMosaic), and publishes the robot's path (nav_msgs/Path, `exploration_path`) and the frontiers and
the current plan (visualization_msgs/MarkerArray, `exploration_markers`) for RViz or Foxglove.

start_on_launch:=true runs one mission at start (the demo) and exits when it ends. On SIGINT or SIGTERM a running
mission ends as `aborted` (its goal aborted, the reason in the result's message) before the node goes, so that no
client waits for a result for ever. It says at start what it serves and what it waits for, and logs every pause,
resume and mission start (a goal that comes while paused starts paused).
"""
from __future__ import annotations

import sys

from mav_explore_msgs.action import Explore
from mav_explore_msgs.msg import PlannedSegment
from nav_msgs.msg import Path
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Header
from std_srvs.srv import SetBool
from visualization_msgs.msg import MarkerArray

from mav_explore_mapper import interface as mapper_names
from mav_explore_mapper.client import MapperUnavailable
from mav_explore_mapper.commands import CommandError
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.interface import FRAME_ID
from mav_explore_mapper.ros_transport import RosTransport
from mav_explore_missions.agents import AGENTS, make_agent
from mav_explore_missions.interface import EXPLORE_ACTION, MARKERS_TOPIC, PATH_TOPIC, PAUSE_SERVICE
from mav_explore_missions.markers import mission_markers, path_message
from mav_explore_missions.mission import MISSION_PLANNER, Mission, MissionConfig
from mav_explore_missions.ros_io import LiveMissionIO, RosMissionIO, ServerAgent
from mav_explore_planning.planners import PLANNERS, make_planner, planning_clearance
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.interface import GET_ACTION_SERVICE
from mav_explore_ros.names import namespaced
from mav_explore_ros.runtime import StartupError, declare, declare_settings, spin_node, stop_requested

PUBLISH_EVERY = 10  # steps between path, marker and feedback publications
GOAL_SETTINGS = ("max_distance_m", "return_home")  # MissionConfig settings each Explore goal gives
NO_REVISIT_STEPS = EnvConfig().no_revisit_steps  # the shipped model's (mav_explore_rl/models/dqn.json)


class ExploreNode(Node):
    def __init__(self) -> None:
        super().__init__("explore_node")
        mapper_namespace = declare(self, "mapper_namespace", "", "namespace of the mapper_node to explore with")
        self.mode = declare(self, "mode", "sim", "the mapper's mode: 'sim' (a mission resets it) or 'live' "
                            "(another stack's robot flies the mapper's goals)")
        self.settle_scans = declare(self, "settle_scans", 5, "live mode: answers without progress after which a "
                                    "move counts as refused", 1, 1000)
        self.agent_name = declare(self, "agent", "dqn", f"local agent: {', '.join(AGENTS)} (dqn: policy_server_node)")
        self.policy_service = namespaced(declare(self, "policy_namespace", "",
                                                 "namespace of policy_server_node (agent dqn)"), GET_ACTION_SERVICE)
        self.planner_name = declare(self, "global_planner", MISSION_PLANNER,
                                    f"global planner: none, {', '.join(PLANNERS)}")
        # the mission's settings but those each goal gives (a goal's max_steps 0: this node's)
        self.mission_settings = declare_settings(self, MissionConfig, skip=GOAL_SETTINGS)
        self.seed = declare(self, "seed", 0, "seed of the random agent", 0, 2**31 - 1)
        self.no_revisit_steps = declare(self, "no_revisit_steps", NO_REVISIT_STEPS, "agent dqn: mask the moves "
                                        "back to the robot's last poses, as the served model was trained (its "
                                        "no_revisit_steps; the shipped model's by default; 0: none)", 0, 10**6)
        self.start_on_launch = declare(self, "start_on_launch", False, "run one mission at start, then exit")
        timeout = declare(self, "timeout", 10.0, "seconds to wait for the mapper's or policy server's answers",
                          0.1, 600.0)
        if self.mode not in ("sim", "live"):
            raise StartupError(f"parameter 'mode' must be 'sim' or 'live', got '{self.mode}'")
        if self.agent_name not in AGENTS:
            raise StartupError(f"parameter 'agent' must be one of {', '.join(AGENTS)}, got '{self.agent_name}'")
        if self.planner_name != "none" and self.planner_name not in PLANNERS:
            raise StartupError(f"parameter 'global_planner' must be none or one of {', '.join(PLANNERS)}, got "
                               f"'{self.planner_name}'")
        self.config = MapperConfig()
        self.transport = RosTransport(mapper_namespace, timeout, mapper_config=self.config)
        self.transport.cancelled = stop_requested
        self.path_pub = self.create_publisher(Path, PATH_TOPIC, 1)
        self.markers_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, 1)
        self.mission: Mission | None = None
        self.goal_handle = None
        self._finished = None  # the result future of the running mission
        self._server = ActionServer(self, Explore, EXPLORE_ACTION, execute_callback=self._execute,
                                    goal_callback=self._on_goal, cancel_callback=self._on_cancel)
        self._timer = self.create_timer(0.0, self._tick)
        self._timer.cancel()
        self.paused = False
        self.create_service(SetBool, PAUSE_SERVICE, self._on_pause)
        self._executing = False  # an action goal's execute callback has not returned yet
        if self.start_on_launch:
            self._launch_timer = self.create_timer(0.0, self._launch)
        self._say_what_it_serves(mapper_namespace)

    def _say_what_it_serves(self, mapper_namespace: str) -> None:
        def rooted(name: str) -> str:  # as the transport's own node (namespace /) resolves it
            return "/" + name.lstrip("/")
        mapper = ", ".join(f"'{rooted(namespaced(mapper_namespace, name))}'" for name in (
            (mapper_names.ACTION_TOPIC, mapper_names.STEP_RESULT_TOPIC) if self.mode == "live" else
            (mapper_names.RESET_SERVICE, mapper_names.ACTION_TOPIC, mapper_names.STEP_RESULT_TOPIC)))
        server = f", and policy_server_node on '{rooted(self.policy_service)}'" if self.agent_name == "dqn" else ""
        missions = "one mission now (start_on_launch), then it exits" if self.start_on_launch else \
            f"missions on action '{self.resolve_topic_name(EXPLORE_ACTION)}' (mav_explore_msgs/Explore)"
        self.get_logger().info(
            f"serving {missions}, pause_exploration on '{self.resolve_service_name(PAUSE_SERVICE)}'; path on "
            f"'{self.resolve_topic_name(PATH_TOPIC)}', markers on '{self.resolve_topic_name(MARKERS_TOPIC)}'. "
            f"A mission (mode {self.mode}, agent {self.agent_name}, global planner {self.planner_name}) waits for "
            f"mapper_node on {mapper}{server}")

    # --------------------------------------------------------------------------------------------- missions
    def _on_goal(self, goal) -> GoalResponse:
        if self.mission is not None:
            self.get_logger().warning("a mission is running: goal refused (cancel it first)")
            return GoalResponse.REJECT
        planner = goal.global_planner or self.planner_name
        if planner != "none" and planner not in PLANNERS:
            self.get_logger().warning(f"goal refused: unknown global planner '{planner}'")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        self._timer.reset()  # a paused mission's tick must run to see the cancel
        return CancelResponse.ACCEPT

    def _launch(self) -> None:
        self._launch_timer.cancel()
        try:
            self._begin(None, Explore.Goal())
        except (MapperUnavailable, ValueError, CommandError) as exc:
            self.get_logger().error(f"mission not started: {exc}")
            self.exit_code = 1
            self.context.try_shutdown()

    async def _execute(self, goal_handle):
        self._finished, self._executing = Future(), True
        try:
            self._begin(goal_handle, goal_handle.request)
        except (MapperUnavailable, ValueError, CommandError) as exc:
            goal_handle.abort()
            self.get_logger().error(f"mission not started: {exc}")
            return Explore.Result(end_reason="error", message=str(exc), coverage=float("nan"))
        else:
            return await self._finished
        finally:
            self._executing = False

    def finish(self):
        """On SIGINT or SIGTERM (spin_node calls it): a running mission ends as aborted, its goal with it; the
        condition that the goal's result has been handed to the action server."""
        if self.mission is not None:
            self._end("aborted", "explore_node was stopped (SIGINT or SIGTERM) during the mission")
        return lambda: not self._executing

    def _begin(self, goal_handle, goal) -> None:
        needed = planning_clearance(self.config)
        planner_name = goal.global_planner or self.planner_name
        config = MissionConfig(**{**self.mission_settings, "max_steps": goal.max_steps or
                                  self.mission_settings["max_steps"]},
                               max_distance_m=goal.max_distance_m, return_home=goal.return_home)
        self.io = LiveMissionIO(self.transport, self.config.resolution, self.settle_scans) if self.mode == "live" \
            else RosMissionIO(self.transport, self.config.resolution)
        first = self.io.start()
        agent = ServerAgent(self.transport, self.policy_service, 0, self.no_revisit_steps) \
            if self.agent_name == "dqn" else \
            make_agent(self.agent_name, needed, seed=self.seed)
        self.mission = Mission(self.io, agent, make_planner(planner_name, needed), config, first, needed)
        self.goal_handle = goal_handle
        paused = " paused (resume it with pause_exploration, data false)" if self.paused else ""
        self.get_logger().info(f"mission started{paused}: agent {self.agent_name}, global planner {planner_name}, "
                               f"budget {config.max_steps} steps")
        if not self.paused:
            self._timer.reset()

    def _tick(self) -> None:
        mission = self.mission
        if mission is None:
            return
        if self.goal_handle is not None and self.goal_handle.is_cancel_requested:
            return self._end("cancelled")
        if self.paused:
            self._timer.cancel()  # resumed by the pause service
            return
        try:
            mission.step()
        except (MapperUnavailable, ValueError, CommandError) as exc:
            if stop_requested():
                return
            self.get_logger().error(f"mission stopped: {exc}")
            return self._end("error", str(exc))
        if mission.result.steps % PUBLISH_EVERY == 0 or mission.done:
            self._publish(mission)
        if mission.done:
            self._end(mission.result.end_reason)

    def _end(self, reason: str, message: str = "") -> None:
        self._timer.cancel()
        mission, self.mission = self.mission, None
        self._publish(mission)
        r = mission.result
        result = Explore.Result(end_reason=reason, message=message, coverage=float(r.coverage[-1]), steps=r.steps,
                                distance_m=r.distance_m, collisions=r.collisions, planner_calls=r.planner_calls,
                                planned_segments=[PlannedSegment(first_step=first, last_step=last, kind=kind)
                                                  for first, last, kind in r.planned_segments()])
        self.get_logger().info(f"mission ended ({reason}): coverage {r.coverage[-1]:.3f}, {r.steps} steps, "
                               f"{r.distance_m:.1f} m, {r.collisions} collisions, {r.planner_calls} planner calls")
        if self.goal_handle is not None:
            {"cancelled": self.goal_handle.canceled, "error": self.goal_handle.abort,
             "aborted": self.goal_handle.abort}.get(reason, self.goal_handle.succeed)()
            self._finished.set_result(result)
        elif self.start_on_launch:
            self.context.try_shutdown()  # the demo's mission is over: main() cleans up
        self.goal_handle = None

    def _on_pause(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        """data true: the running mission holds the robot where it is (no command is sent); false: it goes on."""
        changed, self.paused = self.paused != bool(request.data), bool(request.data)
        if self.mission is not None:
            self._publish(self.mission)
            self._timer.reset()  # a pause takes effect at the next tick, between two moves
        response.success = True
        response.message = ("paused" if self.paused else "running") if self.mission is not None else \
            f"no mission running; the next one starts {'paused' if self.paused else 'running'}"
        if changed:
            at = f" at step {self.mission.result.steps}" if self.mission is not None else ""
            self.get_logger().info(f"{'paused' if self.paused else 'resumed'}{at}: {response.message}")
        return response

    # ------------------------------------------------------------------------------------------- publishing
    def _publish(self, mission: Mission) -> None:
        header = Header(stamp=self.get_clock().now().to_msg(), frame_id=FRAME_ID)
        r = mission.result
        self.path_pub.publish(path_message(r.path, header))
        self.markers_pub.publish(mission_markers(mission, self.io.known_map(), header))
        if self.goal_handle is not None:
            state = "paused" if self.paused else "local" if mission.plan is None else \
                ("home" if mission.plan.kind == "home" else "global")
            self.goal_handle.publish_feedback(Explore.Feedback(
                state=state, coverage=float(r.coverage[-1]), steps=r.steps, distance_m=r.distance_m,
                collisions=r.collisions, planner_calls=r.planner_calls))

    def destroy_node(self) -> None:
        self._server.destroy()
        self.transport.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    # Its steps wait on its own rclpy context: signals must only ask it to stop (see spin_node).
    return spin_node(ExploreNode, args, own_signals=True)


if __name__ == "__main__":
    sys.exit(main())
