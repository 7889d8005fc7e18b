# CPU companion of recipes/cartpole_swingup.yaml (about 500 s per variant on a 2-core CPU):
# N = 128 swing-ups (paper: 5000), 200 epochs, 4 ADMM iterations with DAgger (beyond the paper:
# 4 states per trajectory that the policy visits in the torch model are re-solved by the DDP
# expert and added to the demonstrations), the iteration kept by its mean cost on 64 validation
# starts, standardized action units, and a 2x128 MLP instead of the paper's 2x8.
# The pole angle is an angle on the circle (task option wrap_angle, session 14, §20): the cost
# wraps the angle residual, so a start may swing up either way round, and the policy observes
# cos/sin of the angle. With the raw angle tracked to 0 (sessions 8-13) the optimum changes
# strategy inside the start box (theta0 ~ 2.8), every policy blurred that jump, and 7-13 % of
# the test starts failed undisturbed; wrapped, `none` failed on 1 % of the validation starts
# (PyBullet) and 0.2 % of 1000 development starts (model), against 3 % and 4.0 % before.
# The validation mean cost is flat after the 4th ADMM iteration (730 / 731 / 733 at 4 / 5 / 6).
# Test starts, three seeds, every variant (session 14): <= 2 % unstable undisturbed and under noise.
# The -0.05 kg mismatch (half the pole's mass) made the R = 1e-3 swing-ups overshoot the top and
# spin: 88-96 % unstable on the test starts, the TO baseline's own feedback 66 %. Session 15
# (§21, validation starts, `none`): with R = 1e-1 the teacher's own feedback fails on 5 %, but a
# policy cloned from it on 93 %; teaching it the DDP's gains (learner.feedback_noise 0.1) gives
# 0 / 0 / 0 / 4 % (undisturbed / sensor / transition / mismatch; 0.2: 0 / 0 / 0 / 7 %), at a
# 59 mm median pole-tip error undisturbed (R = 1e-3: 17 mm). Test starts, three seeds: every variant
# 0 % unstable undisturbed and under noise; under the mismatch 22-39 % on average, 0-94 % with the
# training seed (SAR 22 +- 21 %, the TO baseline 7 %).
# Earlier choices (§14, §18, validation starts): 2x128 and 200 epochs, the nearest-neighbour
# warm start of the teacher (teacher.neighbour_seeds: 64).
#   veronica train recipes/cartpole_swingup_cpu.yaml --run-dir runs/cartpole_cpu
seed: 0
task:
  name: cartpole_swingup
  num_initial_conditions: 128
  options:
    wrap_angle: true      # periodic angle cost and cos/sin observation (§20)
    R: 1.0e-1             # costlier control: the teacher's own feedback withstands -0.05 kg (§21)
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
  max_iterations: 4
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
  feedback_noise: 0.1     # teach the DDP's gains: u + K dx on perturbed states (§21)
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
