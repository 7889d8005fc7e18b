"""TorchRL environments over tasks (torch model and PyBullet) and disturbance transforms."""

from .bullet_task_env import MIN_LINK_MASS, BulletTaskEnv
from .sensor_noise import SensorNoise
from .task_env_base import TaskEnvBase
from .torch_task_env import TorchTaskEnv
from .transition_noise import TransitionNoise

__all__ = [
    "MIN_LINK_MASS",
    "BulletTaskEnv",
    "SensorNoise",
    "TaskEnvBase",
    "TorchTaskEnv",
    "TransitionNoise",
]
