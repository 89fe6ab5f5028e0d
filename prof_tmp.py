import cProfile, pstats, torch, time
torch.set_num_threads(1)
from benchmarks.speed import config
from daqn import envs, pipeline
from daqn.dqn import loop
def run(steps=3000):
    cfg = config("env=cartpole", "pretrain=none")
    plugin = envs.plugin(cfg.env); env = plugin.make()
    state = loop.init_state(pipeline.initial_qnetwork(cfg, env), env, cfg.agent, cfg.semantics, 0)
    t = time.perf_counter()
    loop.train(state, env, cfg.agent, cfg.semantics, steps, lambda q: {}, lambda m, s: None, eval_every=10**9, log_every=100, seed=0)
    return steps / (time.perf_counter() - t)
print(run(), run())
cProfile.run("run()", "/tmp/p.out")
p=pstats.Stats("/tmp/p.out"); p.sort_stats("tottime").print_stats(30)
