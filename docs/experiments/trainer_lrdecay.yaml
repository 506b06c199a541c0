# Ablation of the default preset: the learning rate falls linearly from 1e-4 to 1e-5 over the run's steps
# (learning_rate_final_fraction 0.1), against the fall of rooms coverage after 25 k steps of a constant rate.
trainer_node:
  ros__parameters:
    learning_rate_final_fraction: 0.1
