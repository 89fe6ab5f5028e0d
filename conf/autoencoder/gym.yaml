# Auto-encoder for any gymnasium env (env=gym): CartPole's settings, ours for this family.
epochs: 25
batch_size: 32               # ours: the paper gives none (Keras' default is 32)
optimizer: adam
lr: 0.001                    # ours: Keras' Adam default
augment: null                # no augmentation for vector inputs
reuse: true                  # reuse a finished MLflow auto-encoder run with the same ae_key
wait_minutes: 60             # ours: how long to wait for another job training the same one (from its start)
