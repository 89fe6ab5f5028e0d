# Plain DQN: no pretraining, the encoder starts from random weights.
corpus: none
samples: 0
