<!-- The learner host of a run over many hosts: trainer_node learns from the actors of learn_actors.launch.xml on
     any host of the same ROS_DOMAIN_ID and publishes its weights to their policy servers. It ending ends the launch
     (the checkpoint is written on the way out).
       ros2 launch mav_explore learn_learner.launch.xml actors:=8 output:=runs/hosts
     A policy_server_node here is only for actors on hosts without one of their own (policy_server:=true); two
     servers on one get_action would both answer every request. -->
<launch>
  <arg name="actors" default="2" description="most actors whose transitions the trainer takes (all hosts together)"/>
  <arg name="trainer_config" default="$(find-pkg-share mav_explore)/config/trainer_node.yaml"
       description="the learner's parameters: config/trainer_node.yaml, or a preset (trainer_default.yaml, trainer_thesis.yaml)"/>
  <arg name="output" default="runs/ros" description="folder for trainer_node's checkpoint.pt and model.pt"/>
  <arg name="policy_server" default="false" description="also serve get_action from this host"/>
  <arg name="device" default="cpu" description="torch device of the updates: cpu, or cuda on a GPU learner host"/>

  <node pkg="mav_explore" exec="trainer_node" on_exit="shutdown">
    <param from="$(var trainer_config)"/>
    <param name="output" value="$(var output)"/>
    <param name="actors" value="$(var actors)"/>
    <param name="device" value="$(var device)"/>
  </node>
  <group if="$(var policy_server)">
    <node pkg="mav_explore" exec="policy_server_node" on_exit="shutdown">
      <param name="checkpoint" value="none"/>
    </node>
  </group>
</launch>
