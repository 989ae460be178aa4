# The paper's figure-8 experiment (slungsim paper runs it with the UDE on and off).
name: figure8-paper
description: >-
  Paper preset, figure-8, 63 s: the constant delta_c plus 0.3 U(0,1) noise on every body until
  31.5 s, UDE on. Set ude to false for the comparison run.
trajectory: figure8
preset: paper
seed: 0
duration: 63
ude: true
