# A trained policy as bytes, so that no shared file system is needed: trainer_node -> policy_server_node
# (reliable, transient local: a policy server that starts late gets the latest).
string FORMAT_DQN="mav_explore_dqn/1"   # torch.save of mav_explore_rl.training.policy_checkpoint
std_msgs/Header header
uint64 version                   # counts up from 1 with every publication of one trainer
string format                    # FORMAT_DQN
uint64 steps                     # environment steps the policy was trained on
uint8[] data
