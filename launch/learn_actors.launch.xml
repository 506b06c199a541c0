<!-- Actors on one host of many (Ape-X on DDS): the actors with ids first_actor .. last_actor of a run of `actors`,
     each a mapper_node and an env_node in namespace actorN (N its id), sending to the trainer_node of
     learn_learner.launch.xml on any host of the same ROS_DOMAIN_ID; each actor's epsilon is its rung N - 1 on Ape-X's
     ladder of `actors`. A policy_server_node on this host answers these actors' get_action, with the trainer's
     newest weights, so that no observation crosses the network.
       ros2 launch mav_explore learn_actors.launch.xml first_actor:=5 last_actor:=8 actors:=8
     Jazzy's launch XML has no loop and this project's launcher no arithmetic in $(eval): the groups for actor ids 1
     to 16 are written out, each started when first_actor <= N <= last_actor; ids above 16 are refused. -->
<launch>
  <arg name="first_actor" default="1" description="the lowest actor id on this host, 1 to 16"/>
  <arg name="last_actor" default="2" description="the highest actor id on this host, first_actor to 16"/>
  <arg name="actors" default="2" description="actors in the whole run, on all hosts: the size of the epsilon ladder"/>
  <arg name="world" default="primitives"
       description="the actors' worlds (a kind without seed: a new world every episode)"/>
  <arg name="policy_server" default="true"
       description="start this host's policy_server_node (false: use another host's)"/>

  <group if="$(var policy_server)">
    <node pkg="mav_explore" exec="policy_server_node">
      <param name="checkpoint" value="none"/>
    </node>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 1')">
    <group if="$(eval '$(var last_actor) &gt;= 1')">
      <push-ros-namespace namespace="actor1"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="1"/>
        <param name="actor_id" value="1"/>
        <param name="actor_index" value="0"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 2')">
    <group if="$(eval '$(var last_actor) &gt;= 2')">
      <push-ros-namespace namespace="actor2"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="2"/>
        <param name="actor_id" value="2"/>
        <param name="actor_index" value="1"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 3')">
    <group if="$(eval '$(var last_actor) &gt;= 3')">
      <push-ros-namespace namespace="actor3"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="3"/>
        <param name="actor_id" value="3"/>
        <param name="actor_index" value="2"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 4')">
    <group if="$(eval '$(var last_actor) &gt;= 4')">
      <push-ros-namespace namespace="actor4"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="4"/>
        <param name="actor_id" value="4"/>
        <param name="actor_index" value="3"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 5')">
    <group if="$(eval '$(var last_actor) &gt;= 5')">
      <push-ros-namespace namespace="actor5"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="5"/>
        <param name="actor_id" value="5"/>
        <param name="actor_index" value="4"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 6')">
    <group if="$(eval '$(var last_actor) &gt;= 6')">
      <push-ros-namespace namespace="actor6"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="6"/>
        <param name="actor_id" value="6"/>
        <param name="actor_index" value="5"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 7')">
    <group if="$(eval '$(var last_actor) &gt;= 7')">
      <push-ros-namespace namespace="actor7"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="7"/>
        <param name="actor_id" value="7"/>
        <param name="actor_index" value="6"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 8')">
    <group if="$(eval '$(var last_actor) &gt;= 8')">
      <push-ros-namespace namespace="actor8"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="8"/>
        <param name="actor_id" value="8"/>
        <param name="actor_index" value="7"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 9')">
    <group if="$(eval '$(var last_actor) &gt;= 9')">
      <push-ros-namespace namespace="actor9"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="9"/>
        <param name="actor_id" value="9"/>
        <param name="actor_index" value="8"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 10')">
    <group if="$(eval '$(var last_actor) &gt;= 10')">
      <push-ros-namespace namespace="actor10"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="10"/>
        <param name="actor_id" value="10"/>
        <param name="actor_index" value="9"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 11')">
    <group if="$(eval '$(var last_actor) &gt;= 11')">
      <push-ros-namespace namespace="actor11"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="11"/>
        <param name="actor_id" value="11"/>
        <param name="actor_index" value="10"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 12')">
    <group if="$(eval '$(var last_actor) &gt;= 12')">
      <push-ros-namespace namespace="actor12"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="12"/>
        <param name="actor_id" value="12"/>
        <param name="actor_index" value="11"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 13')">
    <group if="$(eval '$(var last_actor) &gt;= 13')">
      <push-ros-namespace namespace="actor13"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="13"/>
        <param name="actor_id" value="13"/>
        <param name="actor_index" value="12"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 14')">
    <group if="$(eval '$(var last_actor) &gt;= 14')">
      <push-ros-namespace namespace="actor14"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="14"/>
        <param name="actor_id" value="14"/>
        <param name="actor_index" value="13"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 15')">
    <group if="$(eval '$(var last_actor) &gt;= 15')">
      <push-ros-namespace namespace="actor15"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="15"/>
        <param name="actor_id" value="15"/>
        <param name="actor_index" value="14"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
  <group if="$(eval '$(var first_actor) &lt;= 16')">
    <group if="$(eval '$(var last_actor) &gt;= 16')">
      <push-ros-namespace namespace="actor16"/>
      <node pkg="mav_explore" exec="mapper_node">
        <param name="world" value="$(var world)"/>
      </node>
      <node pkg="mav_explore" exec="env_node">
        <param name="world" value="$(var world)"/>
        <param name="seed" value="16"/>
        <param name="actor_id" value="16"/>
        <param name="actor_index" value="15"/>
        <param name="actors" value="$(var actors)"/>
        <param name="policy" value="server"/>
        <param name="wait_for_mapper" value="true"/>
        <param name="send_transitions" value="true"/>
        <param name="noisy_exploration" value="true"/>
        <remap from="get_action" to="/get_action"/>
        <remap from="transitions" to="/transitions"/>
        <remap from="trainer_progress" to="/trainer_progress"/>
      </node>
    </group>
  </group>
</launch>
