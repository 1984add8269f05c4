"""Object-centric gymnasium environments and the spec they share.

Importing this package registers the env grid with gymnasium::

    gymnasium.make("daft/PushSwitch-2P-v2")             # 2 boxes, training latents
    gymnasium.make("daft/PushSwitch-3S-L-v2")           # 3 switches, unseen latents (3-S (L+O))
    gymnasium.make("daft/PushSwitch-Single-v2")         # one box or switch, for D_single
    gymnasium.make("daft/PushSwitch-v2", n_boxes=4, n_switches=1, obs_mode="pixels")
    gymnasium.make("daft/Spriteworld-ObjectGoal-Train-v0")         # OCRL Spriteworld: task × split
    gymnasium.make("daft/Spriteworld-Single-v0", obs_mode="pixels") # one sprite, for D_single
    gymnasium.make("daft/Stacking-8B-UnseenMass-v0")               # 8 blocks to stack, unseen masses
"""

from envs.registry import ENV_IDS, make, register_all
from envs.spec import Attribute, EnvSpec, ObjectBatch, ObjectClass

register_all()

__all__ = ["ENV_IDS", "Attribute", "EnvSpec", "ObjectBatch", "ObjectClass", "make", "register_all"]
