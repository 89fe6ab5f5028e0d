"""DAQN: Deep Auto-encoder and Q-Network (Kimura, 2018).

Importing the package loads nothing heavy: `import daqn.envs` registers the gymnasium ids.
"""
