# Pretrain on MNIST digits (an unrelated domain), resized to the input and grey -> RGB.
_target_: daqn.corpora.Mnist   # the class that reads it (daqn/corpora.py)
corpus: mnist
samples: ${env.corpus_samples}
file: null                   # null = mnist.pkl.gz in the data cache ($DAQN_CACHE, else <project>/.cache/daqn), put there by `make
                             # setup`
