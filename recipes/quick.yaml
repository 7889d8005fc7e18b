# Quick demo: cart-pole swing-up, the paper's four variants, small N and few epochs.
# About 3 min on the shared 2-core CPU including the PyBullet evaluation on 100 ICs.
#   veronica train recipes/quick.yaml [--run-dir DIR] [key=value ...]
seed: 0
task:
  name: cartpole_swingup
  num_initial_conditions: 128
  options:                # a narrower start box than the task's default (half of it)
    init_low: [-0.25, 2.8416, -0.25, -0.25]    # x, θ = π - 0.3, ẋ, θ̇
    init_high: [0.25, 3.4416, 0.25, 0.25]      # θ = π + 0.3
teacher:
  # converged TO: warm start from the task's energy-pumping swing-up, control-space LM
  # (benchmarks/teacher_cartpole_iterations.py: ~45 iterations on average, max ~115)
  max_iterations: 100
  tolerance: 1.0e-5
  warm_start: true
  regularization: control
  mu_init: 1.0e-2
  box_gains: always     # box-QP gains from the start: the heuristic is a good guess
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 2
  patience: 1
  pl_steps: 10
  pl_lr: 0.01
policy:
  kind: mlp
  hidden: [64, 64]        # larger than the paper's 2x8 so that the few epochs here fit the demos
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
  epochs: 80
  batch_size: 256
  lr: 3.0e-3
  weight_decay: 1.0e-2
  grad_clip: null
  averaging_fraction: 0.25
evaluation:
  num_initial_conditions: 100
  seed: 10000
  conditions: [undisturbed, sensor_noise, transition_noise, model_mismatch]
  sensor_noise_zeta: 0.01
  transition_noise_zeta: 0.01
  mass_offset: -0.05      # half of the 0.1 kg pole (and 5 % of the 1 kg cart); the paper's
                          # -0.25 kg is for the KUKA arm and would remove the pole entirely
  plot_joint: 1          # pole angle
