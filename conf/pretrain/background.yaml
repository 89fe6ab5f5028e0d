# Pretrain on background images only (no hand): what a robot sees around itself for free.
corpus: background
samples: ${env.corpus_samples}
