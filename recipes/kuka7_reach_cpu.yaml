# CPU companion of recipes/kuka7_reach.yaml (under an hour on a 2-core CPU): the same task,
# network, losses and evaluation; scaled down: N = 256 trajectories (paper-scale: 25000),
# 40 epochs averaged over the last 10 (100 / 25), at most 3 ADMM iterations (15), minibatch
# 512 (256). Measured times: docs/reproduction.md.
#   veronica train recipes/kuka7_reach_cpu.yaml --run-dir runs/kuka7_cpu
seed: 0
task:
  name: kuka7_reach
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
  kind: residual_mlp
  hidden: [256, 256, 256]
  activation: tanh
  normalize: true
loss:
  variants: [none, gaussian, adversarial, stackelberg]
  alpha: 1.0
  epsilon: 5.0e-3
  num_steps: 1
  step_size: 1.0e-4
  init_std: 1.0e-3
  follower: sgd
learner:
  epochs: 40
  batch_size: 512
  lr: 1.0e-3
  weight_decay: 1.0e-2
  grad_clip: 1.0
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
  unstable_factor: 3.0
  plot_joint: 0
