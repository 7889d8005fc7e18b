# Bring your own robot (docs/custom_robot.md): the Franka Panda of pybullet_data, not a KUKA,
# configured from this file alone. Three pitch joints (2, 4, 6: a planar arm), the other four
# joints and the two fingers (one a mimic joint) locked; the paper's four variants, 128
# demonstrations, evaluated in PyBullet on 100 held-out starts.
#   veronica train recipes/custom_arm.yaml [--run-dir DIR] [key=value ...]
seed: 0
task:
  name: urdf_reach
  num_initial_conditions: 128
  options:
    urdf: franka_panda/panda.urdf   # absolute, relative to this file, or inside pybullet_data
    ee_link: panda_hand             # the link whose origin is the task error
    active_joints: [panda_joint2, panda_joint4, panda_joint6]   # null: every revolute joint
    locked_positions: {}            # joint -> angle for locked joints (default 0)
    torque_limits: null             # the URDF's effort limits (87, 87, 12 N m)
    horizon: 150
    position_weight: 100.0          # reach, then hold (as recipes/quick.yaml)
    # start and goal boxes: home ± range (home: the middle of each joint's URDF limits), or
    # explicit boxes {low: [...], high: [...]}; both must lie inside the URDF limits
    position_range: 0.5
    velocity_range: 0.2
    goal_range: 0.5
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  warm_start: true        # computed-torque PD warm start
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 2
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
  epochs: 30
  batch_size: 512
  lr: 1.0e-3
  weight_decay: 1.0e-2
  grad_clip: null
  averaging_fraction: 0.25
evaluation:
  num_initial_conditions: 100
  split: test
  seed: 20000
  validation_seed: 10000
  conditions: [undisturbed, sensor_noise, transition_noise, model_mismatch]
  sensor_noise_zeta: 0.01
  transition_noise_zeta: 0.01
  mass_offset: -0.25
  mass_floor: 0.001       # panda_link7 (0.2 kg) and the fingers (0.1 kg) would weigh < 0: floored
                          # at 1 g, as the simulator did silently before issue 25
  plot_joint: 0
