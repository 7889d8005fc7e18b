# KUKA iiwa 7-DOF reaching at the paper's settings (Appendix C, "7-DOF Kuka Experiment"): the
# residual network 3x256 with the skip from hidden layer 1 to 3, 21-d input (14-d state + 7-d
# goal), N = 25000 trajectories x T = 200 steps, 100 epochs averaged over the last 25,
# lr_p = 1e-3, lr_adv = 1e-4, K = 1, eps = 5e-3, gradient-norm clipping 1; rollouts above 3x the
# TO baseline's maximum cost are unstable and the cost-percentile plot is capped there (the
# paper's 7-DOF figure).
#   veronica train recipes/kuka7_reach.yaml --run-dir runs/kuka7   (days on a 2-core CPU;
#   docs/reproduction.md has the measured per-stage times and the extrapolated total)
# CPU companion (under an hour here): recipes/kuka7_reach_cpu.yaml.
#
# The running position weight of 100 makes the TO "reach, then hold" (see recipes/quick.yaml).
seed: 0
task:
  name: kuka7_reach
  num_initial_conditions: 25000
  options:
    position_weight: 100.0
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  warm_start: true        # computed-torque PD warm start: ~3.5 DDP iterations on kuka7
  max_batch: 4096         # at most 4096 of the 25000 problems iterate at once (~5 GB; one batch
                          # of all would need ~30 GB), one straggler tail for the whole set
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 15
  patience: 1
policy:
  kind: residual_mlp
  hidden: [256, 256, 256] # the paper's 7-DOF residual network
  activation: tanh
  normalize: true
loss:
  variants: [none, gaussian, adversarial, stackelberg]
  alpha: 1.0
  epsilon: 5.0e-3
  num_steps: 1
  step_size: 1.0e-4       # lr_adv of the 7-DOF experiment
  init_std: 1.0e-3
  follower: sgd
learner:
  epochs: 100
  batch_size: 256
  lr: 1.0e-3
  weight_decay: 1.0e-2
  grad_clip: 1.0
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
  unstable_factor: 3.0
  plot_joint: 0
