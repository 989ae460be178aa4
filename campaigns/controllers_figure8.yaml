# Which part of the result is the N-CCM and which the UDE: the paper's figure-8 (paper preset,
# f_b = 3) flown by the N-CCM, the hover LQR and the geometric controller of Lee, Sreenath and
# Kumar (CDC 2013), each with the UDE and without, on the same 1,024 seeded scenarios: initial
# errors in a box around x*(0), the paper's delta_c spread by +-0.2 N per component, uniform
# noise s U(0, 1) with s in [0.2, 0.4] N, and Dryden turbulence (W_20 in [2, 6] m/s) acting
# through the bodies' drag. The error bound is drawn for the N-CCM arms only (docs/controllers.md).
# slungsim campaign campaigns/controllers_figure8.yaml --out out/controllers_figure8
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
wind:
  wind_speed_20ft: [2.0, 6.0]   # m/s: light to moderate turbulence
  altitude_m: 10.0
  airspeed: 5.0
arms:
  - {name: N-CCM + UDE, controller: ccm, ude: true}
  - {name: N-CCM, controller: ccm, ude: false}
  - {name: LQR + UDE, controller: lqr, ude: true}
  - {name: LQR, controller: lqr, ude: false}
  - {name: geometric + UDE, controller: geometric, ude: true}
  - {name: geometric, controller: geometric, ude: false}
grid_dt: 0.1
