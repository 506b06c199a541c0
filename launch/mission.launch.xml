<!-- An exploration mission: a mapper simulating a world, the policy server (the shipped DQN; with agent:=dqn only),
     and explore_node, which serves missions as the `explore` action (or runs one at start with
     start_on_launch:=true, and the launch ends with it). Any of them ending ends the launch.
       ros2 launch mav_explore mission.launch.xml world:=map:/path/to/map.yaml agent:=frontier
       mav-explore launch mission.launch.xml start_on_launch:=true            (this project's venv) -->
<launch>
  <arg name="world" default="rooms:seed=1" description="the mapper's world: primitives:seed=N, rooms:seed=N or map:PATH.yaml"/>
  <arg name="seed" default="0" description="the mapper's first episode seed (the spawn)"/>
  <arg name="map_period" default="1.0" description="seconds between publications of the whole map"/>
  <arg name="agent" default="dqn" description="local agent: dqn (asks the policy server), frontier or random"/>
  <arg name="planner" default="frontier" description="global planner: none, best-position or frontier"/>
  <arg name="max_steps" default="3000" description="step budget of a mission whose goal gives none"/>
  <arg name="start_on_launch" default="false" description="true: one mission at start, then explore_node exits"/>
  <arg name="checkpoint" default="shipped" description="the policy server's model: shipped, a model.pt, or none"/>
  <arg name="namespace" default="" description="namespace of the whole mission, e.g. uav1 (empty: the root)"/>

  <group>
    <push-ros-namespace namespace="$(var namespace)"/>
    <node pkg="mav_explore" exec="mapper_node" on_exit="shutdown">
      <param name="world" value="$(var world)"/>
      <param name="seed" value="$(var seed)"/>
      <param name="map_period" value="$(var map_period)"/>
    </node>
    <!-- Only the dqn agent asks the policy server: the other agents start no torch and no model. -->
    <group if="$(equals $(var agent) dqn)">
      <node pkg="mav_explore" exec="policy_server_node" on_exit="shutdown">
        <param name="checkpoint" value="$(var checkpoint)"/>
      </node>
    </group>
    <node pkg="mav_explore" exec="explore_node" on_exit="shutdown">
      <param name="agent" value="$(var agent)"/>
      <param name="global_planner" value="$(var planner)"/>
      <param name="max_steps" value="$(var max_steps)"/>
      <param name="start_on_launch" value="$(var start_on_launch)"/>
      <!-- The three nodes start together and the mapper answers its first reset only once it has imported its
           libraries and built its world: on the loaded 2-core VM, the first run from a fresh clone took more than
           the node's default 10 s, and the start_on_launch mission ended before it began. -->
      <param name="timeout" value="60.0"/>
    </node>
  </group>
</launch>
