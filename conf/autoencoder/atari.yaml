# Auto-encoder for Breakout frames (paper Sec. III-B): MSE, SGD lr 0.01, 25 epochs.
epochs: 25
batch_size: 128              # the paper's run names show batch 128
optimizer: sgd
lr: 0.01
augment: null                # no augmentation for game screens
reuse: true                  # reuse a finished MLflow auto-encoder run with the same ae_key
wait_minutes: 180            # ours: how long to wait for another job training the same one (from its start; the full AE takes ~1
                             # h here)
