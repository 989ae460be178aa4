# The scale test of the local engine: the figure-8 campaign's draws (campaigns/figure8_ude.yaml)
# on 100,000 scenarios of 10 s, UDE on only. About 10^8 scenario-steps; see docs/benchmarks.md.
# slungsim campaign campaigns/figure8_100k.yaml --out out/figure8_100k --compile --shard 1024
trajectory: figure8
preset: paper
duration: 10.0
scenarios: 100000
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
grid_dt: 0.1
