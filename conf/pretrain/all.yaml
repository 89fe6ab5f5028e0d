# Pretrain on everything the env can show without rewards: random-policy observations
# (CartPole, Atari) or all camera images, hands and background (RPS).
_target_: daqn.corpora.EnvObservations   # the class that reads it (daqn/corpora.py)
corpus: all
samples: ${env.corpus_samples}
