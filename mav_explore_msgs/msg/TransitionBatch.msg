# Consecutive records of one actor's episodes, oldest first: what env_node sends trainer_node.
# Record k is either the first frame of an episode (actions[k] = -1) or the step that took actions[k] from the
# record before it (in this batch or the previous one of this actor) and led to frame k. Frames are bit-packed:
# np.packbits of the (frame_channels, frame_height, frame_width) uint8 frame (every value 0 or 255), C order,
# ceil(frame_channels * frame_height * frame_width / 8) bytes each, concatenated. A frame's path trail (the
# actors' third channel with a trail) is not sent: it is a function of the poses, so each record carries its
# window's corner instead and the trainer redraws the trail from the corners of the frames before it.
uint8 RUNNING=0
uint8 TERMINATED=1
uint8 TRUNCATED=2
std_msgs/Header header
uint32 actor_id
uint64 incarnation               # this run of the actor (its start time in ns): a restarted actor is a new run
uint64 sequence                  # counts this run's batches from 0: a gap means records were lost
uint64 policy_version            # version of the policy that chose the newest action here (0: none, random)
uint32 frame_channels            # channels sent: 2, the known mask and the walls (never the trail)
uint32 frame_height
uint32 frame_width
uint8[] frames
int8[] actions                   # -1: an episode's first frame; else the move (ActionCommand UP..LEFT) taken
float32[] rewards                # reward of that move (0 at an episode's first frame)
uint8[] endings                  # RUNNING, TERMINATED or TRUNCATED after that move
bool[] collisions                # whether the mapper refused that move (the frame's collision flag)
uint8[] allowed                  # the moves allowed after that frame, 4 bits (bit k: move k; 15: all), the
                                 # shield's and the refused move's: the learner's target chooses among them
float64[] corners                # with a trail: per record its window's corner x, y in metres (the submap's
                                 # origin, StepResult.submap.origin), 2 values each; empty without a trail
