"""Online agents: the interface the adaptation protocol drives, the linear learner, BLR-HAC, the Online
Transformer baseline, and :func:`make_agent` to build any of them by name."""

from .base import Agent, OnlineAgent
from .blrhac import BLRHACAgent
from .factory import AGENTS, make_agent, population_theta
from .linear import LinearAgent
from .online_transformer import OnlineTransformerAgent

__all__ = [
    "AGENTS",
    "Agent",
    "BLRHACAgent",
    "LinearAgent",
    "OnlineAgent",
    "OnlineTransformerAgent",
    "make_agent",
    "population_theta",
]
