# What the mapper answers to one ActionCommand (or to a reset).
std_msgs/Header header
uint64 episode_id
uint64 step_id                   # the ActionCommand's step_id; 0 right after a reset
LocalMap submap
uint32 new_voxels                # cells that became known with this step
bool collision                   # the thesis' collision warning
geometry_msgs/Pose pose          # robot pose in "map"
uint32 known_voxels              # cells known so far in this episode
float32 coverage                 # observed share of the free space observable from where the robot can go; NaN in live mode
float32 coverage_connected       # observed / every free cell connected to the spawn region (ground truth); NaN where unknown
string error                     # empty, or why the command was refused (then nothing moved)
