# CPU companion of recipes/kuka7_reach.yaml (about 50 min per seed on a 2-core CPU): the same
# task, network, losses and evaluation; scaled down: N = 512 trajectories (paper-scale: 25000),
# 100 epochs averaged over the last quarter, at most 2 ADMM iterations (15), minibatch 512 (256).
# Beyond the paper, chosen on the validation starts (docs/reproduction.md §16-17, `none`):
# standardized action units, and the DDP-feedback augmentation (learner.feedback_noise: half of
# every minibatch perturbed, labelled u + K dx with the expert's gains): 26 % unstable without
# it, 9 / 6 / 0 % with sigma = 0.05 / 0.1 / 0.2. More epochs or data without it did not help.
#   veronica train recipes/kuka7_reach_cpu.yaml --run-dir runs/kuka7_cpu
seed: 0
task:
  name: kuka7_reach
  num_initial_conditions: 512
  options:
    position_weight: 100.0
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  warm_start: true
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 2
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
  action_units: standardized
learner:
  epochs: 100
  batch_size: 512
  lr: 1.0e-3
  weight_decay: 1.0e-2
  grad_clip: 1.0
  averaging_fraction: 0.25
  feedback_noise: 0.2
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
