"""Allocators: Meta-SAC, SAC, PPO, baselines and the one-slot reference solver."""

from vlc.alloc.types import Allocation, Allocator, Observation

__all__ = ["Allocation", "Allocator", "Observation"]
