# CPU companion of recipes/cartpole_swingup.yaml (about 1000 s per variant on a 2-core CPU):
# N = 128 swing-ups (paper: 5000), 200 epochs, 6 ADMM iterations with DAgger (beyond the paper:
# 4 states per trajectory that the policy visits in the torch model are re-solved by the DDP
# expert and added to the demonstrations), the iteration kept by its mean cost on 64 validation
# starts, standardized action units, and a 2x128 MLP instead of the paper's 2x8.
# Why (docs/reproduction.md §14, on the validation starts, seed 10000, `none` only): plain BC of
# the 2x8 network swings up 11 % of the starts in the torch model (2x64: 48 %); with DAgger the
# 2x8 policy is still 74 % unstable in PyBullet after 4 iterations, the 2x64 one 2 %.
# Session 12 (§18): the DDP's swing-ups from theta0 in [2.8, pi) fell into a local optimum of
# twice the cost (median 1900 against 700-1000 around them), which the nearest-neighbour warm
# start removes (teacher.neighbour_seeds: 64); 2x128 and 200 epochs then cut the unstable share
# under the -0.05 kg mismatch from 92 % to 33 % on the validation starts (undisturbed 3 % either
# way). On the test starts it is no better than before: 10.0 +- 3.0 % unstable undisturbed over
# three seeds, every failure starting at theta0 in [2.55, 3.0], where the DDP changes strategy.
#   veronica train recipes/cartpole_swingup_cpu.yaml --run-dir runs/cartpole_cpu
seed: 0
task:
  name: cartpole_swingup
  num_initial_conditions: 128
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  warm_start: true
  regularization: control
  mu_init: 1.0e-2
  box_gains: always
  neighbour_seeds: 64     # 64 swing-ups first, every other one from its best neighbour (§18)
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 6
  patience: 1
  relabel_states: 4
  select: validation
  validation_starts: 64
policy:
  kind: mlp
  hidden: [128, 128]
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
  action_units: standardized
learner:
  epochs: 200
  batch_size: 256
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
  mass_offset: -0.05      # half of the 0.1 kg pole (the paper's -0.25 kg is for the KUKA arm)
  plot_joint: 1          # pole angle
