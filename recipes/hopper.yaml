# The paper's hybrid-locomotion experiment (Sec. 4, Fig. "hopper"): the planar single-leg hopper
# with heel and toe contacts hops forward to a target, the TO baseline replayed open loop in
# PyBullet against the policies (cost-percentile plot over 100 held-out starts), at a scale this
# 2-core CPU runs in about an hour (variants side by side: --share-from).
#   veronica train recipes/hopper.yaml [--run-dir DIR] [--resume] [key=value ...]
#
# Paper settings where stated: AdamW lr 1e-3, SGD follower, K = 1, α = 1, ε = 1e-2 (one of the
# paper's two), model averaging over the last quarter of the epochs.
# Not the paper's: a 3x64 MLP with weight decay 1e-4 (the paper's 3x24 with 1e-2, on N = 64
# hops, learned to stand where it starts: upright at the target on 0-15 % of the PyBullet
# rollouts, 1-14 % even in the torch model; docs/reproduction.md section 11, session 4).
# Scaled down: N = 256 trajectories (T = 80 steps of 0.01 s, 4 contact sub-steps each), DDP from
# the designed hop for at most 25 iterations (solutions kept even when the 1e-6 tolerance is not
# met: they are hops that lowered the cost 5-15x), 3 ADMM iterations of 150 epochs each.
# Beyond the paper: DAgger with the DDP expert (behaviour cloning alone compounds its errors on
# this unstable manoeuvre): after each policy update 2 states per trajectory that the policy
# visits in PyBullet from the training starts (before it falls) are re-solved by the DDP from the
# task's designed hop in the torch model and added to the data; the ADMM iteration whose policy,
# rolled out in PyBullet from 256 validation starts of the training distribution (their own
# seed, not the evaluation's), has the lowest mean cost is kept. The DAgger rollouts run in
# PyBullet, not in the torch model, because the model cannot see the soft-contact model's gap to
# PyBullet's rigid contacts: with them in the model SAR's seed 2 stood on 100 % of the validation
# starts in the model and on 75 % of the held-out starts in PyBullet; with them in PyBullet SAR
# stands on 95 / 100 / 97 % in three seeds. The validation in PyBullet kept the same iterations
# as one in the model would have (docs/reproduction.md section 11, session 7); it is kept because
# it measures what the evaluation measures. The held-out evaluation starts stay untouched by any
# choice. R = 1e-2 (the task's default, written out so that runs of this recipe
# share stages): with R = 1e-4 the DDP's hops are knife-edge (docs/reproduction.md section 11).
# The TO baseline is the DDP solution of every held-out start, its controls replayed open loop in
# PyBullet (rigid contacts: the model gap of the soft-contact model), as the paper does.
seed: 0
task:
  name: hopper_hop
  num_initial_conditions: 256
  options: {R: 1.0e-2}
teacher:
  max_iterations: 25
  tolerance: 1.0e-6
  warm_start: true
  drop_unconverged: false
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 3
  patience: 1
  relabel_states: 2
  relabel_warm_start: task
  relabel_env: pybullet
  select: validation
  validation_starts: 256
  validation_env: pybullet
policy:
  kind: mlp
  hidden: [64, 64, 64]
  activation: tanh
  normalize: true
loss:
  variants: [none, gaussian, adversarial, stackelberg]
  alpha: 1.0
  epsilon: 1.0e-2
  num_steps: 1
  step_size: 5.0e-3
  init_std: 1.0e-3
  follower: sgd
learner:
  epochs: 150
  batch_size: 256
  lr: 1.0e-3
  weight_decay: 1.0e-4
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
  mass_floor: 0.001       # the 0.2 kg foot would weigh -0.05 kg: floored at 1 g, as the simulator
                          # did silently before issue 25 (the measured results unchanged)
  baseline: open_loop
  plot_joint: 1
