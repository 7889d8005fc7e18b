# Quick demo: cart-pole swing-up, the paper's four variants, small N and few epochs.
# Finishes in a few minutes on a 2-core CPU including the PyBullet evaluation on 100 ICs.
#   veronica train recipes/quick.yaml [--run-dir DIR] [key=value ...]
seed: 0
task:
  name: cartpole_swingup
  num_initial_conditions: 32
teacher:
  max_iterations: 25
  tolerance: 1.0e-5
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 2
  patience: 1
  pl_steps: 10
  pl_lr: 0.01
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
  epochs: 40
  batch_size: 128
  lr: 1.0e-2
  weight_decay: 1.0e-2
  grad_clip: null
  averaging_fraction: 0.25
evaluation:
  num_initial_conditions: 100
  seed: 10000
  conditions: [undisturbed, sensor_noise, transition_noise, model_mismatch]
  sensor_noise_zeta: 0.01
  transition_noise_zeta: 0.01
  mass_offset: -0.25      # the paper's KUKA mismatch; cart-pole's pole is 0.1 kg, so this
                          # removes it (floored at MIN_LINK_MASS): a drastic mismatch here
  plot_joint: 1          # pole angle
