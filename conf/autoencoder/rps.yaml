# Convolutional auto-encoder for the camera images (paper Sec. III-C): MSE, Adam, 30 epochs,
# random shifting, rotating and flipping (computed on the fly, on the training device).
epochs: 30
batch_size: 32               # ours: the paper gives none (Keras' default)
optimizer: adam
lr: 0.001                    # ours: Keras' Adam default
augment:
  shift: 0.1                 # ours: up to 10% of the width/height each way
  rotate: 15                 # ours: degrees each way
  flip: true                 # horizontal flip with probability 0.5
reuse: true                  # reuse a finished MLflow auto-encoder run with the same ae_key
wait_minutes: 120            # ours: how long to wait for another job training the same one (from its start)
