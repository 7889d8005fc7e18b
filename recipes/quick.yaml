# Quick demo (README's first command, 1-2 min on a 2-core CPU): KUKA iiwa 3-DOF reaching, the
# paper's four variants, 128 demonstrations, evaluated in PyBullet on 100 held-out starts.
#   veronica train recipes/quick.yaml [--run-dir DIR] [key=value ...]
#
# Why this task and not the cart-pole swing-up: the policy is time-invariant (input = state +
# goal, as in the paper), so it can only imitate TO trajectories that describe a time-invariant
# behaviour. Cart-pole swing-ups from 128 starts leave 45-64 % of the BC policies unstable in
# every variant (docs/reproduction.md). KUKA reaching with a running position weight of 100 (the
# task's default 1 makes the DDP arrive exactly at t = T, which no time-invariant policy can
# imitate: 7 cm median final error whatever the data) is "reach, then hold": BC policies then
# reach within ~1 mm. T = 150 (1.5 s) keeps the demo short; the arm settles in about 1 s.
seed: 0
task:
  name: kuka3_reach
  num_initial_conditions: 128
  options:
    horizon: 150
    position_weight: 100.0
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  warm_start: true        # computed-torque PD warm start: DDP converges in a few iterations
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 2
  patience: 1
policy:
  kind: mlp
  hidden: [64, 64]        # the paper's kuka3 network
  activation: tanh
  normalize: true         # ε and σ below are in standardized observation units
loss:
  variants: [none, gaussian, adversarial, stackelberg]
  alpha: 1.0
  epsilon: 5.0e-3         # the paper's values (App. C.1)
  num_steps: 1
  step_size: 5.0e-3
  init_std: 1.0e-3
  follower: sgd
learner:
  epochs: 30
  batch_size: 512
  lr: 1.0e-3
  weight_decay: 1.0e-2
  grad_clip: null
  averaging_fraction: 0.25
evaluation:
  num_initial_conditions: 100
  split: test            # the held-out test starts (seed); develop on evaluation.split=validation
  seed: 20000
  validation_seed: 10000  # where settings are chosen (every evaluation up to session 7 used it)
  conditions: [undisturbed, sensor_noise, transition_noise, model_mismatch]
  sensor_noise_zeta: 0.01
  transition_noise_zeta: 0.01
  mass_offset: -0.25      # the paper's per-link mass mismatch
  plot_joint: 0           # joint 2 (first active joint), as in the paper's Figure
