# A search around the shipped default's training settings (models/ccm_default.json): 16 trials,
# poor ones stopped by ASHA from epoch 1 on, the rest certified on 32,768 held-out samples per
# set at lambda = 0.5 and ranked by p1 on the trajectory envelope.
#   slungsim sweep sweeps/default.yaml --out out/sweep
name: ccm-default
trials: 16
seed: 0
certify_samples: 32768
certify_lambda: 0.5
certify_horizon_s: 63.0
cpus_per_trial: 2            # the default's two torch threads
early_stopping: {kind: asha, grace_epochs: 1, reduction_factor: 2}
train:                       # the same for every trial (slungsim train's fields)
  arch: c3m-structured
  n_val: 8192
  batch: 1024
  small_error_fraction: 0.25
  envelope_fraction: 0.3
  hard_steps: 1
  compile: true
space:                       # each trial draws one value of each
  lam: {choice: [0.5, 0.75, 1.0]}
  margin: {uniform: [0.1, 0.3]}
  metric_hidden: {choice: [64, 128, 256]}
  n_train: {choice: [589824, 1179648, 1572864]}
  epochs: {int: [3, 6]}
  lr: {loguniform: [1.0e-3, 4.0e-3]}
  uref_half: {uniform: [3.0, 4.0]}
