# A run of a mission's steps flown from a global plan (the other steps are the local agent's), as evaluate's JSON
# lists them in `planned_segments`: trajectory pictures draw these steps in the plan's colour.
uint32 first_step                # steps count from 1 (step 0 is the start pose)
uint32 last_step                 # the run's last step, included
string kind                      # the plan's kind: best-position | frontier | home
