# The same 1-cosine gust on the payload twice: first with the UDE off, then with it on.
name: gust-payload-ude-off-then-on
description: >-
  Hover. A 10 m/s 1-cosine gust along x on the payload's drag (peak 1.2 N on a payload at rest,
  1 s to the peak) at 5 s with the UDE off; the UDE goes on at 12 s; the same gust at 20 s.
trajectory: hover
preset: paper
seed: 0
duration: 30
ude: false
events:
  - {at: 5, action: add, name: gust-1, disturbance: {kind: gust, amplitude: 10, rise_s: 1, direction: [1, 0, 0], target: payload}}
  - {at: 12, action: pause, note: "the UDE goes on"}
  - {at: 12, action: ude, enabled: true}
  - {at: 20, action: add, name: gust-2, disturbance: {kind: gust, amplitude: 10, rise_s: 1, direction: [1, 0, 0], target: payload}}
