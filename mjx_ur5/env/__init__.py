"""The UR5 reach environment on MJX: config, environment, targets, batching wrapper."""

from mjx_ur5.env.config import EnvConfig
from mjx_ur5.env.reach import OBS_SIZE, OBS_SLICES, REWARD_TERMS, UR5Reach, load_model, make_env
from mjx_ur5.env.targets import held_out_episodes, target_set_keys
from mjx_ur5.env.wrappers import AutoResetVmap, default_reset_slots

__all__ = ["AutoResetVmap", "EnvConfig", "OBS_SIZE", "OBS_SLICES", "REWARD_TERMS", "UR5Reach",
           "default_reset_slots", "held_out_episodes", "load_model", "make_env",
           "target_set_keys"]
