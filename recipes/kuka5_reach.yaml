# KUKA iiwa 5-DOF reaching (joints 1, 2, 4, 5, 6) at the paper's settings (Appendix C): 3x64 MLP,
# 15-d input (10-d state + 5-d goal), N = 5000 trajectories x T = 300 steps (as for 3-DOF; the
# paper gives no separate N for 5-DOF), 300 epochs averaged over the last 75, lr_p = 1e-3,
# lr_adv = 5e-3, K = 1, eps = 5e-3, ADMM until Q_BC stops decreasing (at most 15 iterations).
#   veronica train recipes/kuka5_reach.yaml --run-dir runs/kuka5   (days on a 2-core CPU;
#   docs/reproduction.md has the measured per-stage times and the extrapolated total)
# CPU companion (under an hour here): recipes/kuka5_reach_cpu.yaml.
#
# The running position weight of 100 makes the TO "reach, then hold" (kuka3 finding in
# docs/reproduction.md: with the task's default 1 the DDP arrives exactly at t = T, which no
# time-invariant policy can imitate).
seed: 0
task:
  name: kuka5_reach
  num_initial_conditions: 5000
  options:
    position_weight: 100.0
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  warm_start: true        # computed-torque PD warm start (kuka5 from zero torques can stall)
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 15
  patience: 1
policy:
  kind: mlp
  hidden: [64, 64, 64]    # the paper's 5-DOF network
  activation: tanh
  normalize: true         # eps and sigma in standardized observation units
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
  epochs: 300
  batch_size: 256
  lr: 1.0e-3
  weight_decay: 1.0e-2
  grad_clip: null
  averaging_fraction: 0.25
  storage: disk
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
