# Light Dryden turbulence (MIL-HDBK-1797 low altitude) over a mean wind, the whole flight.
name: dryden-turbulence
description: >-
  Figure-8, UDE on. A 5 m/s mean wind along x with light turbulence (W_20 = 7.7 m/s, 15 kt) at
  10 m altitude from the start; the field is seeded by the run's seed.
trajectory: figure8
preset: paper
seed: 0
duration: 63
events:
  - at: 0
    action: add
    name: turbulence
    disturbance: {kind: dryden, mean_wind: [5, 0, 0], wind_speed_20ft: 7.7, altitude_m: 10}
