# Table 1 of the paper (3-DOF KUKA reaching, four variants, four disturbance conditions) at a
# scale this 2-core CPU runs in under an hour, with three training seeds (mean ± std across
# seeds in RUN/report.md, each seed's own report in RUN/seed<k>/).
#   veronica train recipes/kuka3_table1.yaml [--run-dir DIR] [--resume] [key=value ...]
#
# The paper's settings (App. C.1) where they fit: T = 300 steps of 0.01 s, 2x64 tanh MLP on the
# 9-d input, AdamW lr 1e-3, SGD follower lr_adv = 5e-3, K = 1, ε = 5e-3, σ = 1e-3, α = 1, model
# averaging over the last quarter of the epochs, ρx = 10, ρu = 1, ADMM until Q_BC stops
# decreasing, ζ = 0.01, -0.25 kg per link. Scaled down: N = 256 trajectories (paper 5000),
# 40 epochs (paper 300), at most 3 ADMM iterations, batch 512 (paper: not stated).
# Changed: running position weight 100 (reach, then hold; see recipes/quick.yaml) and ε, σ
# measured in standardized observation units (policy.normalize).
seeds: [0, 1, 2]
task:
  name: kuka3_reach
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
  hidden: [64, 64]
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
learner:
  epochs: 40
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
