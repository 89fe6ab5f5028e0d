# Sandven (2016): copy only the first encoder layer; AE and DQN settings as DAQN.
depth: 1
freeze: false
