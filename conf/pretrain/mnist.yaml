# Pretrain on MNIST digits (an unrelated domain), resized to the input and grey -> RGB.
corpus: mnist
samples: ${env.corpus_samples}
