# @package agent
# keras-rl's DQNAgent with no policy given: EpsGreedyQPolicy(eps=0.1) from the first step and
# nb_steps_warmup=1000 (rl/agents/dqn.py, rl/policy.py); RPS's default, named to sweep against `annealed`.
warmup: 1000
exploration:
  kind: eps_greedy
  eps_start: 0.1
  eps_end: 0.1
  eps_steps: 1
