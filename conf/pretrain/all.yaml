# Pretrain on everything the env can show without rewards: random-policy observations
# (CartPole, Atari) or all camera images, hands and background (RPS).
corpus: all
samples: ${env.corpus_samples}
