# KUKA iiwa pick-and-place at the paper's settings (Section 4 "Learning Multimodal Dynamics",
# Appendix C "3-DOF Kuka Experiments"): the 3-DOF planar arm with a grasp flag in its state and
# in the policy input (10-d: 6-d state + 3-d goal + flag); where the flag is 1 a 5 kg object is
# held at the flange (in the DDP model and in PyBullet), half of the trajectories carry it.
# 2x64 MLP, N = 5000 trajectories x T = 300 steps, 300 epochs averaged over the last 75,
# lr_p = 1e-3, lr_adv = 5e-3, K = 1, eps = 5e-3.
#   veronica train recipes/kuka_pick_place.yaml --run-dir runs/pick_place   (days on a 2-core CPU)
# CPU companion (under an hour here): recipes/kuka_pick_place_cpu.yaml.
# plots/grasp_torques.png is the paper's figure: each policy's torques from one start, without
# and with the object.
#
# The running position weight of 100 makes the TO "reach, then hold" (see recipes/quick.yaml).
seed: 0
task:
  name: kuka_pick_place
  num_initial_conditions: 5000
  options:
    position_weight: 100.0
    payload_mass: 5.0
    grasp_probability: 0.5
    torque_limits: iiwa14    # the real iiwa 14's 320 / 176 / 40 N m on joints 2 / 4 / 6 (URDF: 300)
teacher:
  max_iterations: 100
  tolerance: 1.0e-6
  warm_start: true        # computed-torque PD on the free or the loaded model, per the flag
admm:
  rho_x: 10.0
  rho_u: 1.0
  max_iterations: 15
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
  action_units: standardized   # each joint's torque in units of its demonstrations' std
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
  mass_offset: -0.25      # per arm link; the object's 5 kg are left unchanged
  plot_joint: 0
