"""Push & Switch (pybullet): push boxes onto goals and turn switches to goal angles."""

from envs.push_switch.env import PushSwitchEnv
from envs.push_switch.task import LATENT_SETS, SPEC, PushSwitchTask, split_name

__all__ = ["LATENT_SETS", "SPEC", "PushSwitchEnv", "PushSwitchTask", "split_name"]
