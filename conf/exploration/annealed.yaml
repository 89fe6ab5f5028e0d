# @package agent
# Our earlier RPS schedule, kept for an ablation (exploration=annealed): epsilon from 1.0 to 0.1
# over the first 10% of the DQN steps and 100 warm-up steps (both ours; the paper says only
# "epsilon-greedy").
warmup: 100
exploration:
  kind: eps_greedy
  eps_start: 1.0
  eps_end: 0.1
  eps_steps: ${daqn_tenth:${train.steps}}
