# trainer_node -> its actors (reliable, transient local, the latest only): how far it has taken each actor's stream
# of TransitionBatch. An actor more than max_batches_ahead batches ahead of what it reads here waits for the trainer
# (a sample-to-insert rate limiter, as replay services such as Reverb have), so that no batch is lost.
std_msgs/Header header
uint64 trainer_id                # this trainer's run (its start time in ns): a new one takes streams as it finds them
uint32[] actor_ids               # every actor taken from so far
uint64[] incarnations            # per actor: the run taken from now (TransitionBatch.incarnation of its batches)
uint64[] next_sequences          # per actor: the sequence of that run's batch expected next (all before it taken
                                 # or lost)
uint64[] actor_lost_batches      # per actor: batches missing from that run's sequence since its first taken
uint64 steps                     # environment steps learned from (transitions stored)
uint64 updates                   # learning updates made
uint64 skipped                   # transitions received but skipped: their episode's start was lost
uint64 lost_batches              # batches missing from the actors' sequences, all runs of all actors
