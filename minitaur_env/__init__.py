"""A gymnasium package for learning to walk on a Minitaur with minimal human effort (Ha et al., CoRL 2020).

Importing it registers ``MinitaurReal-v0``::

    import gymnasium as gym
    import minitaur_env

    env = gym.make("MinitaurReal-v0", terrain="flat", task="forward")
"""

from gymnasium.envs.registration import register

from minitaur_env.effort import HumanEffort
from minitaur_env.scheduler import FOUR_TASKS, TWO_TASKS
from minitaur_env.tasks import TASKS
from minitaur_env.terrain import TERRAINS
from minitaur_env.workspace import WORKSPACE_PRESETS, Workspace

__all__ = ["FOUR_TASKS", "TASKS", "TERRAINS", "TWO_TASKS", "WORKSPACE_PRESETS", "HumanEffort", "Workspace"]

# No max_episode_steps: the env enforces its own time limit (``episode_duration_s``), so that a user's duration
# and the truncation reason stay in one place.
register(id="MinitaurReal-v0", entry_point="minitaur_env.env:MinitaurRealEnv")
