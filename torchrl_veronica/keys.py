"""Tensordict key names shared by every layer (docs/architecture.md: keys live in one place).

Batch dims come first: ``[B]`` for a set of problems, ``[B, T]`` for trajectories.
"""

# Policy / environment
OBSERVATION = "observation"  # policy input: state ⊕ goal ⊕ flags
ACTION = "action"  # control (torque / force); in demonstrations: the expert (teacher) control
STATE = "state"  # full simulator state x = [q, q̇] (⊕ task flags)
GOAL = "goal"  # task goal (e.g. goal joint configuration)
FLAG = "flag"  # task mode flag (e.g. grasp state for pick-and-place)
REWARD = "reward"  # negative stage cost
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
STEP_COUNT = "step_count"

# Teacher output (per problem [B] and per trajectory [B, T])
COST = "cost"
CONVERGED = "converged"
ITERATIONS = "iterations"
FEEDBACK_GAIN = "feedback_gain"  # K_t [B, T, nu, nx]
FEEDFORWARD = "feedforward"  # k_t [B, T, nu]

# Demonstrations (per-step samples)
TRAJECTORY_ID = "trajectory_id"
TIME_INDEX = "time_index"

# ADMM consensus variables
STATE_PL = "state_pl"
ACTION_PL = "action_pl"
DUAL_STATE = "dual_state"
DUAL_ACTION = "dual_action"

# Loss outputs
LOSS_BC = "loss_bc"
LOSS_SMOOTH = "loss_smooth"
