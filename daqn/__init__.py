"""DAQN: Deep Auto-encoder and Q-Network (Kimura, 2018)."""

import daqn.envs  # noqa: F401  (registers the daqn/ gymnasium ids)
