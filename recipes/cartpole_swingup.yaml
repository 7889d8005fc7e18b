# Cart-pole swing-up at the paper's settings (Section 4, Appendix C):
# 2x8 MLP, AdamW lr 1e-3, SGD follower lr_adv 5e-3, K=1, eps=5e-3, alpha=1,
# 300 epochs with model averaging over the last 75, rho_x in {1, 10, 50}, rho_u = 1,
# ADMM until Q_BC stops decreasing (5-15 iterations), N = 5000 trajectories (T = task horizon).
# The pole angle is an angle on the circle (wrap_angle: the paper gives no cost): with the raw
# angle tracked to 0, the paper's 2x8 network left 74 % of the starts unstable even with DAgger
# (docs/reproduction.md §14); wrapped and observed as cos/sin, the same network at N = 128 failed
# on 2 % of the validation starts (§20).
seed: 0
task:
  name: cartpole_swingup
  num_initial_conditions: 5000
  options:
    wrap_angle: true
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  # Warm start from the task's energy-pumping swing-up heuristic and a control-space
  # Levenberg-Marquardt schedule: ~2.3x fewer DDP iterations than zero controls with
  # state-space regularization, and lower-cost swing-ups (benchmarks/teacher_cartpole_iterations.py).
  warm_start: true
  regularization: control
  mu_init: 1.0e-2
  box_gains: always     # box-QP gains from the start: the heuristic is a good guess
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 15
  patience: 1
policy:
  kind: mlp
  hidden: [8, 8]
  activation: tanh
loss:
  variants: [none, gaussian, adversarial, stackelberg]
  alpha: 1.0
  epsilon: 5.0e-3
  num_steps: 1
  step_size: 5.0e-3
  init_std: 1.0e-3
  follower: sgd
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
  mass_offset: -0.05      # half of the 0.1 kg pole (and 5 % of the 1 kg cart); the paper's
                          # -0.25 kg is for the KUKA arm and would remove the pole entirely
  plot_joint: 1          # pole angle
