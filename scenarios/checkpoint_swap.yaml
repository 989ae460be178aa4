# The controller's networks change in flight.
name: checkpoint-swap
description: >-
  Figure-8, UDE on, flying the shipped ccm_default networks; at 20 s the authors' networks
  (acc2026_authors) take over, with the run's f_b and saturation.
trajectory: figure8
preset: paper
seed: 0
duration: 40
checkpoint: ccm_default
events:
  - {at: 20, action: checkpoint, name: acc2026_authors}
