# Ablation of the default preset: gamma 0.995 instead of 0.99 (a horizon of about 200 steps instead of 100: the
# rooms behind a door pay far ahead). mav-explore train --config docs/experiments/trainer_gamma995.yaml
trainer_node:
  ros__parameters:
    gamma: 0.995
