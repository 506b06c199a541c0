# Ablation of the default preset: 5-step returns instead of 3 (a door out of an explored room pays only after
# several steps without discoveries). mav-explore train --config docs/experiments/trainer_nstep5.yaml
trainer_node:
  ros__parameters:
    n_step: 5
