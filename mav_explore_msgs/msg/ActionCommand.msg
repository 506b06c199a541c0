# One move of the robot in the global frame, answered by exactly one StepResult with the same step_id.
uint8 UP=0                       # +y
uint8 DOWN=1                     # -y
uint8 RIGHT=2                    # +x
uint8 LEFT=3                     # -x
std_msgs/Header header
uint64 step_id
uint8 action
float32 magnitude                # metres; 0 means the node's default (0.5)
