# Plain DQN: no pretraining, the encoder starts from random weights.
_target_: daqn.corpora.NoCorpus   # the class that reads it (daqn/corpora.py)
corpus: none
samples: 0
