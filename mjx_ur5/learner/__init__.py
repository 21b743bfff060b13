"""DDPG and TD3 in Flax: networks, losses, a jit-able update step, replay buffer, normaliser."""

from mjx_ur5.learner.agent import (
    LearnerConfig,
    LearnerState,
    init_learner,
    policy_action,
    policy_fn,
    update,
)
from mjx_ur5.learner.normalizer import Normalizer
from mjx_ur5.learner.replay import ReplayBuffer, Transition

__all__ = ["LearnerConfig", "LearnerState", "Normalizer", "ReplayBuffer", "Transition",
           "init_learner", "policy_action", "policy_fn", "update"]
