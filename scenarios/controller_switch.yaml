# The controller changes in flight; the UDE's estimates and the attitude loop carry over.
name: controller-switch
description: >-
  Figure-8, UDE on, the paper's disturbance: the hover LQR flies the first 15 s, then the
  geometric controller of Lee, Sreenath and Kumar (CDC 2013), and from 30 s on the N-CCM.
trajectory: figure8
preset: paper
seed: 0
duration: 45
controller: lqr
events:
  - {at: 15, action: controller, controller: geometric}
  - {at: 30, action: controller, controller: ccm}
