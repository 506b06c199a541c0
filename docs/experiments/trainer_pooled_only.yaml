# Ablation of the default preset: the pooled window alone (no full-resolution centre view), as landed before.
# mav-explore train --config docs/experiments/trainer_pooled_only.yaml
trainer_node:
  ros__parameters:
    centre: false
