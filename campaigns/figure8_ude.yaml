# The paper's figure-8 (paper preset: f_b = 3, lambda = 0.5, the shipped checkpoint), UDE on vs
# off, on 1,024 seeded scenarios: initial errors in a box around x*(0), the paper's delta_c
# spread by +-0.2 N per component, and uniform noise s U(0, 1) with s drawn in [0.2, 0.4] N.
# slungsim campaign campaigns/figure8_ude.yaml --out out/figure8_ude
trajectory: figure8
preset: paper
duration: 30.0
scenarios: 1024
seed: 2026
initial_error:
  shape: box
  scale: 1.0
  payload_pos: 0.1    # m
  cable_proj: 0.02    # m
  payload_vel: 0.1    # m/s
  cable_vel: 0.05     # m/s
constant:
  payload: {center: [0.3, -0.2, 0.5], half_width: 0.2}
  drones: {center: [0.3, 0.3, 0.3], half_width: 0.2}
noise:
  kind: uniform
  scale: [0.2, 0.4]
arms:
  - {name: UDE on, ude: true}
  - {name: UDE off, ude: false}
grid_dt: 0.1
