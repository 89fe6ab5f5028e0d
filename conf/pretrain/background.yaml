# Pretrain on background images only (no hand): what a robot sees around itself for free.
_target_: daqn.corpora.EnvObservations   # the class that reads it (daqn/corpora.py)
corpus: background
samples: ${env.corpus_samples}
