# @package _global_
# Rock-paper-scissors camera game as the paper runs it (Kimura 2018, Sec. III-C).
env:
  name: rps
  headline_metric: eval/win_ratio   # what the paper reports; the MLflow comparison view shows it
  id: daqn/RockPaperScissors-v0
  plugin: daqn.envs.rps.RockPaperScissors   # what the pipeline asks of this env (daqn/envs/plugin.py)
  image_size: 120              # paper: images cropped to 120x120 colour
  corpora: [all, background, mnist]
  corpus_samples: 50000        # cap on pretraining images (paper: its whole 50k set)
  images:                      # the embedded set's values are also what a bare gym.make plays on (data/imageset.py)
    path: null                 # a folder of your photos: rock/ paper/ scissors/ [background/] (or train/ and test/ holding
                               # those); null = the generated default set
    count: 50000               # generated set size (paper: 50k photos), balanced over 4 classes
    seed: 0                    # generated set seed: the same images for every run
    mid_change: 0.2            # ours: share of hands caught mid-change between gestures
    workers: 2                 # processes that generate the set
    test_fraction: 0.1         # paper: 90% / 10% train/test split, stratified per class
    split_seed: 0              # the same split for every run, so win ratios are comparable
    cache: null                # null = $DAQN_CACHE, else <project>/.cache/daqn
  network:
    input_scale: 0.00392156862745098   # uint8 pixels -> [0, 1]
    decoder_output: sigmoid
    decoder: transposed        # how the decoder undoes a convolution: transposed | upsample (see conf/env/atari.yaml)
    encoder:                   # paper's network iii: conv-max-conv-conv-max-fc; sizes are ours (not given)
      - {kind: conv, filters: 16, kernel: 5, stride: 2, padding: 2}   # ours: stride 2 keeps 120x120 affordable
      - {kind: maxpool, size: 2}
      - {kind: conv, filters: 32, kernel: 3, padding: 1}
      - {kind: conv, filters: 32, kernel: 3, padding: 1}
      - {kind: maxpool, size: 2}
      - {kind: dense, units: 128}

train:
  steps: 200000                # paper: win ratios reported at 200k DQN steps
  log_every: 500
  checkpoint_every: 10000      # the whole training state, to the job's output folder

video:
  record: true                   # a strip of the agent's last test hands at chosen evaluations (daqn/video.py)

eval:
  every: 5000                  # ours: points of the win-ratio curve
  trials: 4000                 # paper: 4,000 test trials on held-out images
