# 3-DOF KUKA iiwa reaching at the paper's settings (Section 4, Appendix C.1):
# 2x64 MLP on a 9-d input (6-d state + 3-d goal), AdamW lr 1e-3, SGD follower lr_adv 5e-3,
# K=1, eps=5e-3, alpha=1, N=5000 trajectories of T=300 steps, 300 epochs with model averaging
# over the last 75, rho_x in {1, 10, 50}, rho_u = 1; ADMM until Q_BC stops decreasing.
# Table 1 uses zeta = 0.01 and a -0.25 kg per-link mass mismatch.
seed: 0
task:
  name: kuka3_reach
  num_initial_conditions: 5000
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  # Seed the first DDP solve with the task's computed-torque PD torques (KukaReachTask.
  # initial_actions): on kuka7 T=100 DDP then converges in ~3.5 iterations, against ~13 (and
  # 50-100 on some starts) from gravity-holding torques (benchmarks/teacher_throughput.py).
  warm_start: true
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 15
  patience: 1
policy:
  kind: mlp
  hidden: [64, 64]
  normalize: true        # standardized inputs/outputs: ε, σ in standardized observation units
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
  mass_offset: -0.25
  plot_joint: 0          # joint 2 (first active joint), as in the paper's Figure
