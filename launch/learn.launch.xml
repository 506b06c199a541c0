<!-- Learning over ROS: trainer_node learns from the episodes of `actors` env_nodes, each with its own mapper in
     namespace actorN (N = 1 .. actors), which move by asking policy_server_node; the server takes the trainer's
     newest weights. The trainer or the server ending ends the launch (the checkpoint is written on the way out).
       ros2 launch mav_explore learn.launch.xml actors:=2 output:=runs/ros
     The launch XML of ROS 2 Jazzy has no loop: the actor groups are written out up to 4, each but the first
     started only `if` actors is at least its number; `actors` must be one of 1, 2, 3, 4. More actors, on more
     hosts: learn_learner.launch.xml and learn_actors.launch.xml. -->
<launch>
  <arg name="actors" default="2" description="env_node actors (each with its own mapper_node), 1 to 4">
    <choice value="1"/>
    <choice value="2"/>
    <choice value="3"/>
    <choice value="4"/>
  </arg>
  <arg name="world" default="primitives" description="the actors' worlds (a kind without seed: a new world every episode)"/>
  <arg name="epsilon" default="0.05" description="the actors' chance of a random move instead of the server's"/>
  <arg name="epsilon_ladder" default="0"
       description="0: every actor's epsilon is `epsilon`; set to `actors`: each its rung of Ape-X's ladder"/>
  <arg name="trainer_config" default="$(find-pkg-share mav_explore)/config/trainer_node.yaml"
       description="the learner's parameters: config/trainer_node.yaml, or a preset (trainer_default.yaml, trainer_thesis.yaml)"/>
  <arg name="output" default="runs/ros" description="folder for trainer_node's checkpoint.pt and model.pt"/>

  <node pkg="mav_explore" exec="trainer_node" on_exit="shutdown">
    <param from="$(var trainer_config)"/>
    <param name="output" value="$(var output)"/>
    <param name="actors" value="$(var actors)"/>
  </node>
  <node pkg="mav_explore" exec="policy_server_node" on_exit="shutdown">
    <param name="checkpoint" value="none"/>
  </node>
  <group>
    <push-ros-namespace namespace="actor1"/>
    <node pkg="mav_explore" exec="mapper_node">
      <param name="world" value="$(var world)"/>
    </node>
    <node pkg="mav_explore" exec="env_node">
      <param name="world" value="$(var world)"/>
      <param name="seed" value="1"/>
      <param name="actor_id" value="1"/>
      <param name="actor_index" value="0"/>
      <param name="actors" value="$(var epsilon_ladder)"/>
      <param name="policy" value="server"/>
      <param name="wait_for_mapper" value="true"/>
      <param name="send_transitions" value="true"/>
      <param name="noisy_exploration" value="true"/>
      <param name="epsilon" value="$(var epsilon)"/>
      <remap from="get_action" to="/get_action"/>
      <remap from="transitions" to="/transitions"/>
      <remap from="trainer_progress" to="/trainer_progress"/>
    </node>
  </group>
  <group if="$(eval '$(var actors) &gt;= 2')">
    <push-ros-namespace namespace="actor2"/>
    <node pkg="mav_explore" exec="mapper_node">
      <param name="world" value="$(var world)"/>
    </node>
    <node pkg="mav_explore" exec="env_node">
      <param name="world" value="$(var world)"/>
      <param name="seed" value="2"/>
      <param name="actor_id" value="2"/>
      <param name="actor_index" value="1"/>
      <param name="actors" value="$(var epsilon_ladder)"/>
      <param name="policy" value="server"/>
      <param name="wait_for_mapper" value="true"/>
      <param name="send_transitions" value="true"/>
      <param name="noisy_exploration" value="true"/>
      <param name="epsilon" value="$(var epsilon)"/>
      <remap from="get_action" to="/get_action"/>
      <remap from="transitions" to="/transitions"/>
      <remap from="trainer_progress" to="/trainer_progress"/>
    </node>
  </group>
  <group if="$(eval '$(var actors) &gt;= 3')">
    <push-ros-namespace namespace="actor3"/>
    <node pkg="mav_explore" exec="mapper_node">
      <param name="world" value="$(var world)"/>
    </node>
    <node pkg="mav_explore" exec="env_node">
      <param name="world" value="$(var world)"/>
      <param name="seed" value="3"/>
      <param name="actor_id" value="3"/>
      <param name="actor_index" value="2"/>
      <param name="actors" value="$(var epsilon_ladder)"/>
      <param name="policy" value="server"/>
      <param name="wait_for_mapper" value="true"/>
      <param name="send_transitions" value="true"/>
      <param name="noisy_exploration" value="true"/>
      <param name="epsilon" value="$(var epsilon)"/>
      <remap from="get_action" to="/get_action"/>
      <remap from="transitions" to="/transitions"/>
      <remap from="trainer_progress" to="/trainer_progress"/>
    </node>
  </group>
  <group if="$(eval '$(var actors) &gt;= 4')">
    <push-ros-namespace namespace="actor4"/>
    <node pkg="mav_explore" exec="mapper_node">
      <param name="world" value="$(var world)"/>
    </node>
    <node pkg="mav_explore" exec="env_node">
      <param name="world" value="$(var world)"/>
      <param name="seed" value="4"/>
      <param name="actor_id" value="4"/>
      <param name="actor_index" value="3"/>
      <param name="actors" value="$(var epsilon_ladder)"/>
      <param name="policy" value="server"/>
      <param name="wait_for_mapper" value="true"/>
      <param name="send_transitions" value="true"/>
      <param name="noisy_exploration" value="true"/>
      <param name="epsilon" value="$(var epsilon)"/>
      <remap from="get_action" to="/get_action"/>
      <remap from="transitions" to="/transitions"/>
      <remap from="trainer_progress" to="/trainer_progress"/>
    </node>
  </group>
</launch>
