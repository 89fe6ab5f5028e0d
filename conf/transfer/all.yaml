# DAQN: copy every encoder layer of the auto-encoder into the Q-network.
depth: all                   # all | N (copy the first N weighted encoder layers)
freeze: false                # true keeps the copied layers fixed during DQN
