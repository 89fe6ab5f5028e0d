"""DAQN: Deep Auto-encoder and Q-Network (Kimura, 2018)."""

from daqn import envs as _envs  # registers the daqn/ gymnasium ids

__all__ = ["_envs"]
