# CPU companion of recipes/kuka5_reach.yaml (under an hour on a 2-core CPU): the same task,
# network, losses and evaluation; scaled down: N = 256 trajectories (paper-scale: 5000),
# 150 epochs averaged over the last quarter (300 / 75), at most 3 ADMM iterations (15), minibatch
# 512 (256). Measured times: docs/reproduction.md.
#   veronica train recipes/kuka5_reach_cpu.yaml --run-dir runs/kuka5_cpu
seed: 0
task:
  name: kuka5_reach
  num_initial_conditions: 256
  options:
    position_weight: 100.0
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  warm_start: true
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 3
  patience: 1
policy:
  kind: mlp
  hidden: [64, 64, 64]
  activation: tanh
  normalize: true
loss:
  variants: [none, gaussian, adversarial, stackelberg]
  alpha: 1.0
  epsilon: 5.0e-3
  num_steps: 1
  step_size: 5.0e-3
  init_std: 1.0e-3
  follower: sgd
  action_units: standardized   # chosen on validation starts (SAR 13 -> 0 % unstable, §15)
learner:
  epochs: 150
  batch_size: 512
  lr: 1.0e-3
  weight_decay: 1.0e-2
  grad_clip: null
  averaging_fraction: 0.25
  progress: false
evaluation:
  num_initial_conditions: 100
  split: test            # the held-out test starts (seed); develop on evaluation.split=validation
  seed: 20000
  validation_seed: 10000  # where settings are chosen (every evaluation up to session 7 used it)
  conditions: [undisturbed, sensor_noise, transition_noise, model_mismatch]
  sensor_noise_zeta: 0.01
  transition_noise_zeta: 0.01
  mass_offset: -0.25
  plot_joint: 0
