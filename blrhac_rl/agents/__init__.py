"""Online agents: the interface the adaptation protocol drives, and the linear learner."""

from .base import Agent, OnlineAgent
from .linear import LinearAgent

__all__ = ["Agent", "LinearAgent", "OnlineAgent"]
