# A steady wind that ramps in and out on the figure-8.
name: wind-ramp
description: >-
  Figure-8, UDE on. A 6 m/s wind along x from 5 s: 10 s linear ramp in, held, 10 s ramp out,
  gone at 30 s. Drag on every body with its own velocity.
trajectory: figure8
preset: paper
seed: 0
duration: 40
events:
  - at: 5
    action: add
    name: breeze
    disturbance: {kind: wind, wind_velocity: [6, 0, 0], ramp_s: 10, duration_s: 25}
