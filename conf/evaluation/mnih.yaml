# @package eval
# Mnih et al. 2015's test of an ALE game, for env=atari: each test game played with epsilon 0.05 for at most 5 minutes
# of play (18,000 emulator frames: 4,500 agent steps at a frame skip of 4). A greedy untrained agent that never presses
# FIRE otherwise plays Breakout's whole 27,000-step cap in every test game; the paper's test stays Breakout's default.
epsilon: 0.05
max_episode_steps: 4500
