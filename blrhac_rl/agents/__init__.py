"""Online agents: the interface the protocols drive, the linear learner, BLR-HAC, the Online Transformer
baseline, and the methods registry that names and builds them."""

from .base import Agent, OnlineAgent
from .blrhac import BLRHACAgent
from .linear import LinearAgent
from .methods import METHODS, AgentParams, Method, make_agent, population_theta
from .online_transformer import OnlineTransformerAgent

__all__ = [
    "METHODS",
    "Agent",
    "AgentParams",
    "BLRHACAgent",
    "LinearAgent",
    "Method",
    "OnlineAgent",
    "OnlineTransformerAgent",
    "make_agent",
    "population_theta",
]
