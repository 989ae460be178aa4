# The flown payload is 30 % heavier than the model the controller, reference and UDE use.
name: heavy-payload
description: >-
  Figure-8, paper preset, payload 1.69 kg flown against a 1.3 kg model. UDE off until 31.5 s,
  then on: the steady error it leaves, and what the estimator removes.
trajectory: figure8
preset: paper
seed: 0
duration: 63
ude: false
plant:
  physical: {m_p: 1.69}
events:
  - {at: 31.5, action: ude, enabled: true}
