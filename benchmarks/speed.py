"""Where DAQN's time goes, against Stable-Baselines3 and a bare PyTorch loop, on this machine.

    python -m benchmarks.speed [--repeats 3] [--only cartpole,conv,ae,latency,replay] [--threads 1]
    python -m benchmarks.speed --only levers --repeats 5 --threads 2  # issue 27's table
    python -m benchmarks.speed --only seeds --threads 1   # issue 38: K seeds' updates as one, K = 1, 4, 8, 16
    python -m benchmarks.speed --only lockstep --threads 1   # issue 38: K seeds' whole training loops in one process
    python -m benchmarks.speed --only sweep [--sweep-seeds 50] [--seeds-per-process 1,10]  # the 150-job CartPole sweep
    python -m benchmarks.speed --only video   # issue 40: what filming adds to a Breakout and a MinAtar run
    python -m benchmarks.speed --only generic   # issue 56: CartPole's dynamics through env=gym and its own plug-in

Every figure is a median over `--repeats` runs, with its range. The sections:
  cartpole  DQN training throughput (steps/s), one gradient step per env step, matched settings
            (the 3x16 network, Adam 1e-3, batch 32, soft target tau 0.01, gamma 0.99, eps-greedy,
            no Double DQN): this project, SB3's DQN (the `test` extra), and a bare eager loop
            (numpy ring buffer, fused Adam) written here as the floor
  conv      one DQN step (act + sample + update) of the RPS network at 120x120 and 64x64 and the
            Nature network at 88x88x4, batch 32: the project's step against the bare forward,
            backward and optimiser step of the same network on a ready batch
  levers    one DQN step (act + sample + one update) of the RPS network at 120x120, the Nature network
            and MinAtar's: as runs take it (fp32), with channels-last weights, with the update under
            torch.compile (its compile time printed), with compile_optimizer=true (MinAtar's RMSprop:
            Adam and SGD are fused already), and under precision=bf16, each as a share of a bare eager fp32
            SGD step (forward, backward, step) of the same network on a ready batch of 32 (and that
            step in channels-last), the ratio taken within each round
  seeds     one DQN update per seed with K replicates stacked (daqn.nets.stacked), K = 1, 4, 8, 16, against the
            update of a single-seed run, per network with its agent's optimiser; and the share of a one-seed update
            that is its matrix products and convolutions, which K seeds compute K times however they are batched
  lockstep  a DQN training loop's time per seed and step with K seeds in lockstep (daqn.dqn.lockstep: acting,
            env steps, replays, batched updates, target syncs), K = 1, 4, 8, 16, against one seed's loop.train:
            CartPole as the paper ran it and MinAtar Breakout as MinAtar runs it
  ae        auto-encoder pretraining throughput (images/s): RPS with its augmentation, Atari
  latency   one RPS decision at 120x120, as `python -m daqn.camera play` makes and times it
  replay    bytes per stored Atari transition (FrameReplay)
  generic   CartPole's dynamics (a 300-step cap, the 3x16 network, the matched settings of `cartpole`) through the
            generic plug-in (env=gym env.id=CartPole-v1) and through the hand-written one (env=cartpole): DQN training
            steps/s, and the seconds of one evaluation of 100 greedy episodes (the hand-written one steps them as one
            numpy array; the generic one as gymnasium's SyncVectorEnv)
  sweep     wall time of `sweeps=cartpole_paper` with --sweep-seeds seeds per method, once per
            --seeds-per-process K (issue 38), each with its verdict, which must agree within their intervals
"""

import argparse
import copy
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

import daqn.cli  # noqa: F401  (prepares the configs on import)
from daqn import envs, optim, paths, pipeline, precision
from daqn.dqn import learner, loop, replay
from daqn.dqn import state as dqn_state
from daqn.envs.plugin import EnvPlugin
from daqn.nets import QNetwork, evaluating
from daqn.nets.stacked import Stacked
from daqn.objectives.ae import AutoEncoding

SECTIONS = ("cartpole", "conv", "levers", "seeds", "lockstep", "ae", "latency", "replay", "sweep", "video", "generic")
CARTPOLE_STEPS = 10_000
MATCHED = ["env=cartpole", "pretrain=none", "semantics=standard", "agent.exploration.kind=eps_greedy", "agent.double_dqn=false",
           "++agent.exploration.eps_start=1.0", "++agent.exploration.eps_end=0.05", "++agent.exploration.eps_steps=1000",
           "agent.warmup=100", "agent.delta_clip=1.0"]  # fmt: skip


def config(*overrides: str) -> DictConfig:
    with initialize_config_dir(config_dir=str(paths.CONF), version_base="1.3"):
        return compose(config_name="experiment", overrides=list(overrides))


def timed(work: Callable[[], float], repeats: int) -> tuple[float, float, float]:
    """Median, min and max of what `work` returns over `repeats` calls."""
    values = [work() for _ in range(repeats)]
    return statistics.median(values), min(values), max(values)


def summaries(rounds: list[list[float]]) -> list[tuple[float, float, float]]:
    """Median, min and max of each measure over rounds (one value of every measure per round)."""
    return [(statistics.median(v), min(v), max(v)) for v in zip(*rounds, strict=True)]


def interleaved(works: list[Callable[[], float]], repeats: int) -> list[tuple[float, float, float]]:
    """`timed` for measures to be compared: rounds of all of them rather than blocks of repeats, as
    this shared machine's speed drifts by tens of percent over minutes."""
    return summaries([[work() for work in works] for _ in range(repeats)])


def row(name: str, figure: tuple[float, float, float], unit: str, ratio: str = "") -> None:
    median, low, high = figure
    print(f"| {name} | {median:,.2f} {unit} | {low:,.2f}–{high:,.2f} | {ratio} |", flush=True)


def trained_cartpole(*overrides: str) -> tuple[DictConfig, EnvPlugin, dqn_state.TrainState, float]:
    """CARTPOLE_STEPS of DQN on `overrides`' env: its config, plug-in, trained state and steps/s."""
    cfg = config(*overrides)
    plugin = envs.plugin(cfg.env)
    plugin.settle()
    env = plugin.make()
    qnet = pipeline.initial_qnetwork(cfg.env.network, cfg.semantics.init, cfg.seed, env)
    state = dqn_state.init_state(qnet, env, cfg.agent, cfg.semantics, 0)
    start = time.perf_counter()
    schedule = dqn_state.Schedule(CARTPOLE_STEPS, eval_every=10**9, log_every=1000)
    loop.train([loop.Seat(state, env, lambda q: {}, lambda m, s: None, 0)], cfg.agent, cfg.semantics, schedule)
    return cfg, plugin, state, CARTPOLE_STEPS / (time.perf_counter() - start)


def project_cartpole() -> float:
    return trained_cartpole(*MATCHED)[-1]


def sb3_cartpole() -> float:
    import gymnasium as gym
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", gym.make("CartPole-v1"), learning_rate=1e-3, buffer_size=50_000, learning_starts=100,
                batch_size=32, tau=0.01, gamma=0.99, train_freq=1, gradient_steps=1, target_update_interval=1,
                exploration_fraction=0.1, exploration_final_eps=0.05, policy_kwargs={"net_arch": [16, 16, 16]},
                device="cpu", seed=0)  # fmt: skip
    start = time.perf_counter()
    model.learn(total_timesteps=CARTPOLE_STEPS)
    return CARTPOLE_STEPS / (time.perf_counter() - start)


def bare_cartpole() -> float:
    """The floor: the same algorithm in the fewest eager lines (numpy ring buffer, fused Adam)."""
    import gymnasium as gym

    env, rng = gym.make("CartPole-v1"), np.random.default_rng(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.ReLU(), torch.nn.Linear(16, 16), torch.nn.ReLU(),
                              torch.nn.Linear(16, 16), torch.nn.ReLU(), torch.nn.Linear(16, 2))  # fmt: skip
    target = copy.deepcopy(net).requires_grad_(False)
    adam = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    size = 50_000
    obs_buf, next_buf = np.zeros((size, 4), np.float32), np.zeros((size, 4), np.float32)
    act_buf, rew_buf, done_buf = np.zeros(size, np.int64), np.zeros(size, np.float32), np.zeros(size, np.float32)
    obs, _ = env.reset(seed=0)
    start = time.perf_counter()
    for step in range(CARTPOLE_STEPS):
        eps = max(0.05, 1.0 - step * 0.95 / 1000)
        if rng.random() < eps:
            action = int(rng.integers(2))
        else:
            with torch.inference_mode():
                action = int(net(torch.from_numpy(obs).unsqueeze(0)).argmax())
        next_obs, reward, terminated, truncated, _ = env.step(action)
        i = step % size
        obs_buf[i], next_buf[i], act_buf[i], rew_buf[i], done_buf[i] = obs, next_obs, action, reward, terminated
        obs = env.reset()[0] if terminated or truncated else next_obs
        if step >= 100:
            idx = rng.integers(min(step + 1, size), size=32)
            o, a, r = torch.from_numpy(obs_buf[idx]), torch.from_numpy(act_buf[idx]), torch.from_numpy(rew_buf[idx])
            with torch.no_grad():
                y = r + 0.99 * (1 - torch.from_numpy(done_buf[idx])) * target(torch.from_numpy(next_buf[idx])).max(1).values
            q = net(o).gather(1, a.unsqueeze(1)).squeeze(1)
            loss = torch.nn.functional.smooth_l1_loss(q, y)
            adam.zero_grad(set_to_none=True)
            loss.backward()
            adam.step()
            with torch.no_grad():
                torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), 0.01)
    return CARTPOLE_STEPS / (time.perf_counter() - start)


def cartpole(repeats: int) -> None:
    # The ratios within each round too: runs made side by side.
    rounds = [[f() for f in (project_cartpole, sb3_cartpole, bare_cartpole)] for _ in range(repeats)]
    ours, sb3, bare = summaries(rounds)

    def ratio(other: int, name: str) -> str:
        within = [r[0] / r[other] for r in rounds]
        return f"{statistics.median(within):.2f}x {name} ({min(within):.2f}–{max(within):.2f} by round)"

    row("CartPole DQN: this project", ours, "steps/s", f"{ratio(1, 'SB3')}, {ratio(2, 'bare')}")
    row("CartPole DQN: Stable-Baselines3", sb3, "steps/s")
    row("CartPole DQN: bare PyTorch loop", bare, "steps/s")


# CartPole's dynamics through the generic plug-in, as env=cartpole runs them: the same cap, network and agent
GENERIC_CARTPOLE = ["env=gym", "agent=cartpole", "env.id=CartPole-v1", "env.max_episode_steps=300",
                    "env.vector_network.encoder=[{kind: dense, units: 16}, {kind: dense, units: 16}, {kind: dense, units: 16}]",
                    *MATCHED[1:]]  # fmt: skip


def plugin_cartpole(overrides: list[str]) -> tuple[float, float]:
    """DQN training steps/s over CARTPOLE_STEPS and the seconds of one 100-episode evaluation, through `overrides`' env."""
    cfg, plugin, state, steps = trained_cartpole(*overrides, "eval.episodes=100")
    evaluator = plugin.evaluator(cfg.eval, cfg.seed)
    start = time.perf_counter()
    evaluator(state.qnet)
    return steps, time.perf_counter() - start


def generic(repeats: int) -> None:
    rounds = [[*plugin_cartpole(GENERIC_CARTPOLE), *plugin_cartpole(MATCHED)] for _ in range(repeats)]
    gym_steps, gym_eval, own_steps, own_eval = summaries(rounds)
    by_round = [r[0] / r[2] for r in rounds]
    row("CartPole-v1 DQN, env=gym", gym_steps, "steps/s", f"{statistics.median(by_round):.2f}x env=cartpole "
        f"({min(by_round):.2f}–{max(by_round):.2f} by round)")  # fmt: skip
    row("CartPole DQN, env=cartpole", own_steps, "steps/s")
    row("100 test episodes, env=gym", gym_eval, "s", f"{statistics.median(r[1] / r[3] for r in rounds):.2f}x env=cartpole")
    row("100 test episodes, env=cartpole", own_eval, "s")


class Case(NamedTuple):
    overrides: list[str]
    shape: tuple[int, ...]  # one observation's
    stack: int  # frames per observation, kept once each (replay.FrameReplay); 0: observations whole
    actions: int
    episode: int  # steps per episode in the filled replay: an RPS game is one step, every transition terminal


CONV = {
    "RPS 120x120": Case(["env=rps", "env.image_size=120"], (120, 120, 3), 0, 3, 1),
    "RPS 64x64": Case(["env=rps", "env.image_size=64"], (64, 64, 3), 0, 3, 1),
    "Breakout 88x88x4": Case(["env=atari"], (88, 88, 4), 4, 4, 200),
    "MinAtar Breakout 10x10x4": Case(["env=minatar"], (10, 10, 4), 0, 6, 200),
}


def conv(repeats: int) -> None:
    for name in ("RPS 120x120", "RPS 64x64", "Breakout 88x88x4"):
        conv_case(name, CONV[name], repeats)


def filled_memory(case: Case) -> tuple[np.ndarray, replay.Replay, np.random.Generator]:
    """1,001 random frames and a replay of 1,000 transitions over them, in episodes of `case.episode` steps."""
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (1001, *case.shape), dtype=np.uint8)
    memory = replay.make(1000, case.shape, np.dtype(np.uint8), "uniform", case.stack)
    for i in range(1000):
        memory.add(frames[i], int(rng.integers(case.actions)), 0.0, frames[i + 1], i % case.episode == case.episode - 1)
    return frames, memory, rng


def dqn_step(cfg: DictConfig, qnet: QNetwork, frames: np.ndarray, memory: replay.Replay, rng: np.random.Generator,
             calls: int, arithmetic: str = "fp32", compiled: bool = False, compile_optimizer: bool = False,
             ) -> Callable[[], float]:  # fmt: skip
    """The project's DQN step, ms per call: act on one frame, sample a batch of 32, one update
    (`compiled`: the update under torch.compile, compiled here and its compile time printed;
    `compile_optimizer`: optim.make's `compiled`)."""
    device = torch.device("cpu")
    target = copy.deepcopy(qnet).requires_grad_(False)
    agent = cfg.agent
    opt = optim.make(agent.optimizer, qnet.parameters(), agent.lr, "agent", agent.get("optimizer_options"), compile_optimizer)
    forward = precision.forward(arithmetic, device)

    def update(batch: replay.Batch) -> dict[str, torch.Tensor]:
        return learner.update(qnet, target, opt, batch, agent.gamma, agent.double_dqn, agent.delta_clip, None, forward)

    if compiled:  # one batch shape: dynamic shapes would only recompile (and fail on MinAtar's, torch 2.13)
        update = torch.compile(update, dynamic=False)
    if compiled or compile_optimizer:
        start = time.perf_counter()
        for _ in range(3):  # the first calls compile (a recompile may follow the first)
            update(memory.sample(32, rng, device))
        what = "update" if compiled else "optimiser's step"
        print(f"(torch.compile of the {what}: {time.perf_counter() - start:.1f} s for its first 3 calls)", flush=True)

    def step() -> float:
        start = time.perf_counter()
        for i in range(calls):
            with torch.no_grad(), evaluating(qnet):
                qnet(torch.as_tensor(frames[i], device=device).unsqueeze(0))
            update(memory.sample(32, rng, device))
        return (time.perf_counter() - start) / calls * 1000

    return step


def conv_case(name: str, case: Case, repeats: int, calls: int = 50) -> None:
    cfg = config(*case.overrides, "pretrain=none", "agent.batch_size=32")
    qnet = QNetwork(cfg.env.network, case.shape, case.actions)
    frames, memory, rng = filled_memory(case)
    full_step = dqn_step(cfg, qnet, frames, memory, rng, calls)
    target = copy.deepcopy(qnet).requires_grad_(False)
    opt = optim.make(cfg.agent.optimizer, qnet.parameters(), cfg.agent.lr, where="agent")
    device = torch.device("cpu")

    ready, gamma = memory.sample(32, rng, device), cfg.agent.gamma

    def bare_step() -> float:
        """The same arithmetic on a ready batch: the act forward, the Double DQN target, Huber loss, Adam."""
        start = time.perf_counter()
        for i in range(calls):
            with torch.inference_mode():
                qnet(torch.from_numpy(frames[i]).unsqueeze(0))
            with torch.no_grad():
                y, live = ready.reward.clone(), ready.terminal == 0
                if live.any():
                    best = qnet(ready.next_obs[live]).argmax(1, keepdim=True)
                    y[live] += gamma * target(ready.next_obs[live]).gather(1, best).squeeze(1)
            q = qnet(ready.obs).gather(1, ready.action.unsqueeze(1)).squeeze(1)
            loss = torch.nn.functional.huber_loss(q, y, delta=1.0)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return (time.perf_counter() - start) / calls * 1000

    ours, bare = interleaved([full_step, bare_step], repeats)
    row(f"conv DQN step, {name}: this project", ours, "ms", f"{ours[0] / bare[0] - 1:+.0%} over bare")
    row(f"conv DQN step, {name}: bare (same arithmetic, ready batch)", bare, "ms")


class Lever(NamedTuple):
    arithmetic: str = "fp32"  # precision
    channels_last: bool = False  # the weights' layout (bf16 puts them channels-last itself)
    compiled: bool = False  # the whole update under torch.compile
    compile_optimizer: bool = False  # only where the optimiser has no fused kernel


LEVERS = {
    "fp32 (as runs take it)": Lever(),
    "fp32, channels-last weights": Lever(channels_last=True),
    "fp32, torch.compile": Lever(compiled=True),
    "fp32, compile_optimizer=true": Lever(compile_optimizer=True),
    "precision=bf16": Lever("bf16"),
}


def levers(repeats: int) -> None:
    where = "native" if precision.native(torch.device("cpu")) else "emulated: no AMX or AVX-512 bf16"
    print(f"(CPU kernels: {torch.backends.cpu.get_cpu_capability()}; bfloat16 {where})", flush=True)
    for name in ("RPS 120x120", "Breakout 88x88x4", "MinAtar Breakout 10x10x4"):
        levers_case(name, CONV[name], repeats)


def levers_case(name: str, case: Case, repeats: int, calls: int = 30) -> None:
    cfg = config(*case.overrides, "pretrain=none", "agent.batch_size=32")
    shape, n_actions = case.shape, case.actions
    frames, memory, rng = filled_memory(case)
    fused = cfg.agent.optimizer in optim.FUSED
    chosen = {name: lever for name, lever in LEVERS.items() if not (lever.compile_optimizer and fused)}

    def project(lever: Lever) -> Callable[[], float]:
        torch.manual_seed(0)
        qnet = QNetwork(cfg.env.network, shape, n_actions)
        if lever.channels_last:
            qnet.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # a documented keyword its stubs lack
        qnet = precision.prepare(qnet, lever.arithmetic)
        return dqn_step(cfg, qnet, frames, memory, rng, calls, lever.arithmetic, lever.compiled, lever.compile_optimizer)

    def bare(channels_last: bool) -> Callable[[], float]:
        """PyTorch as it comes: the same network's forward, MSE, backward and SGD step, fp32, eager."""
        torch.manual_seed(0)
        net = QNetwork(cfg.env.network, shape, n_actions)
        images = torch.rand(32, shape[2], shape[0], shape[1])  # plain NCHW fp32, ready
        if channels_last:
            net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
            images = images.contiguous(memory_format=torch.channels_last)
        sgd = torch.optim.SGD(net.parameters(), lr=0.001)
        targets = torch.rand(32, n_actions)

        def step() -> float:
            start = time.perf_counter()
            for _ in range(calls):
                loss = torch.nn.functional.mse_loss(net.head(net.encoder(images)), targets)
                sgd.zero_grad(set_to_none=True)
                loss.backward()
                sgd.step()
            return (time.perf_counter() - start) / calls * 1000

        return step

    works = [bare(False), bare(True), *(project(lever) for lever in chosen.values())]
    rounds = [[work() for work in works] for _ in range(repeats)]
    figures = summaries(rounds)
    labels = [f"bare eager fp32 SGD step, {name}", f"bare eager fp32 SGD step, {name}, channels-last"]
    labels += [f"DQN step, {name}, {lever}" for lever in chosen]
    for column, (label, figure) in enumerate(zip(labels, figures, strict=True)):
        ratios = [r[column] / r[0] for r in rounds]
        shown = ", ".join(f"{x:.2f}" for x in ratios)
        row(label, figure, "ms", "" if column == 0 else f"{statistics.median(ratios):.2f}x bare (rounds: {shown})")


SEED_GROUPS = (1, 4, 8, 16)
STACKED = {"CartPole 4": Case(["env=cartpole"], (4,), 0, 2, 200), **CONV}


def seeds(repeats: int) -> None:
    """Issue 38: one DQN update of K replicates as one (daqn.nets.stacked), per replicate, against the update a
    single-seed run takes (K = 1: learner.updater, the dense path for CartPole), each network with its own agent's
    optimiser, on a ready batch of 32 per replicate. Goal: at most 0.5x at K = 8 on MinAtar and CartPole."""
    for name, calls in (("CartPole 4", 200), ("MinAtar Breakout 10x10x4", 50), ("Breakout 88x88x4", 5), ("RPS 120x120", 3)):
        seeds_case(name, STACKED[name], repeats, calls)


def seeds_case(name: str, case: Case, repeats: int, calls: int = 30) -> None:
    cfg = config(*case.overrides, "pretrain=none", "agent.batch_size=32")
    agent = cfg.agent
    _, memory, rng = filled_memory(case)  # CartPole's too: random bytes, as floats to its network
    device = torch.device("cpu")

    def a_batch() -> replay.Batch:
        return memory.sample(32, rng, device)

    def networks(k: int) -> list[QNetwork]:
        torch.manual_seed(0)
        return [QNetwork(cfg.env.network, case.shape, case.actions) for _ in range(k)]

    def make_optimizer(params) -> torch.optim.Optimizer:
        return optim.make(agent.optimizer, params, agent.lr, "agent", agent.get("optimizer_options"))

    def single() -> Callable[[], float]:
        (qnet,) = networks(1)
        target = copy.deepcopy(qnet).requires_grad_(False)
        update = learner.updater(qnet, target, make_optimizer(qnet.parameters()), agent.gamma, agent.double_dqn,
                                 agent.delta_clip, None)  # fmt: skip
        batch = a_batch()

        def step() -> float:
            start = time.perf_counter()
            for _ in range(calls):
                update(batch)
            return (time.perf_counter() - start) / calls * 1000

        return step

    def stacked(k: int) -> Callable[[], float]:
        nets = networks(k)
        online, target = Stacked(nets), Stacked([copy.deepcopy(n) for n in nets]).requires_grad_(False)
        opt = make_optimizer(online.trainable())
        batch = learner.stack_batches([a_batch() for _ in range(k)])

        def step() -> float:
            start = time.perf_counter()
            for _ in range(calls):
                learner.update(online, target, opt, batch, agent.gamma, agent.double_dqn, agent.delta_clip, None)
            return (time.perf_counter() - start) / calls * 1000 / k

        return step

    works = [single(), *(stacked(k) for k in SEED_GROUPS)]
    for work in works:  # warm: the first calls pay one-off costs (vmap's and the optimiser's set-up)
        work()
    rounds = [[work() for work in works] for _ in range(repeats)]
    labels = [f"DQN update per seed, {name}, {agent.optimizer}, one seed per process"]
    labels += [f"DQN update per seed, {name}, {k} stacked" for k in SEED_GROUPS]
    for column, (label, figure) in enumerate(zip(labels, summaries(rounds), strict=True)):
        ratios = [r[column] / r[0] for r in rounds]
        row(label, figure, "ms", "" if column == 0 else f"{statistics.median(ratios):.2f}x one seed per process")
    share = products_share(works[0], calls)
    print(
        f"| the matrix products and convolutions of a one-seed update, {name} | {share:.0%} of its time | "
        f"K seeds pay them K times however they are batched: a floor under the ratio |"
    )


# The kernels of the arithmetic itself (forward and backward): what K replicates compute K times over, stacked or not.
PRODUCTS = {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::mkldnn_convolution", "aten::convolution_backward",
            "aten::_slow_conv2d_forward", "aten::_slow_conv2d_backward"}  # fmt: skip


def products_share(update: Callable[[], float], calls: int) -> float:
    """The share of an update's time (`update` runs `calls` of them and returns ms per call) spent in PRODUCTS'
    kernels: their self time under the profiler, over the update's time measured without it."""
    plain = statistics.median(update() for _ in range(3))
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as profiled:
        update()
    kernels = sum(e.self_cpu_time_total for e in profiled.key_averages() if e.key in PRODUCTS) / 1000 / calls
    return kernels / plain


# (overrides, steps timed): past the warm-up, so every step learns
LOCKSTEP = {
    "CartPole, keras-rl loop": (["env=cartpole", "agent.warmup=200"], 1500),
    "MinAtar Breakout, standard loop": (["env=minatar", "agent.warmup=200", "agent.memory=10000"], 500),
}


def lockstep_loops(repeats: int) -> None:
    """Issue 38: whole training loops, per seed and step, K seeds in lockstep against one seed alone (loop.train,
    the dense path for CartPole). No evaluation: it is each seed's own either way. Goal: at most 0.5x at K = 8."""
    for name, (overrides, steps) in LOCKSTEP.items():
        lockstep_case(name, config(*overrides, "pretrain=none"), steps, repeats)


def lockstep_case(name: str, cfg: DictConfig, steps: int, repeats: int) -> None:
    schedule = dqn_state.Schedule(steps, eval_every=steps, log_every=steps)

    def seats(k: int) -> list[loop.Seat]:
        made = []
        for seed in range(k):
            game = envs.plugin(cfg.env).make()
            qnet = pipeline.initial_qnetwork(cfg.env.network, cfg.semantics.init, seed, game)
            state = dqn_state.init_state(qnet, game, cfg.agent, cfg.semantics, seed)
            made.append(loop.Seat(state, game, lambda q: {}, lambda m, s: None, seed))
        return made

    def alone() -> float:
        (one,) = seats(1)
        start = time.perf_counter()
        loop.train([one], cfg.agent, cfg.semantics, schedule)
        return (time.perf_counter() - start) / steps * 1000

    def grouped(k: int) -> Callable[[], float]:
        def work() -> float:
            group = seats(k)
            start = time.perf_counter()
            loop.train(group, cfg.agent, cfg.semantics, schedule)
            return (time.perf_counter() - start) / steps / k * 1000

        return work

    works = [alone, *(grouped(k) for k in SEED_GROUPS)]
    for work in works[:2]:  # warm: vmap's and the optimiser's one-off set-up
        work()
    rounds = [[work() for work in works] for _ in range(repeats)]
    labels = [f"DQN loop step per seed, {name}, one seed per process"]
    labels += [f"DQN loop step per seed, {name}, {k} in lockstep" for k in SEED_GROUPS]
    for column, (label, figure) in enumerate(zip(labels, summaries(rounds), strict=True)):
        ratios = [r[column] / r[0] for r in rounds]
        row(label, figure, "ms", "" if column == 0 else f"{statistics.median(ratios):.2f}x one seed per process")


# (overrides of the protocol, steps timed past the warm-up): Breakout and MinAtar, full and as their CPU presets
FILMED = {
    "Breakout": (["env=atari"], 300),
    "Breakout, preset atari_small": (["env=atari", "preset=atari_small"], 300),
    "MinAtar Breakout": (["env=minatar"], 500),
    "MinAtar Breakout, preset minatar_small": (["env=minatar", "preset=minatar_small"], 500),
}


def videos(repeats: int) -> None:
    """Issue 40: what `video.record` adds to a run, as a share of its DQN steps' time (evaluations left out of the
    run's time, so the share is an upper bound): its films (at most video.max_frames frames each, an untrained
    agent's episode, the longest), against train.steps steps of the training loop. Goal: under 2%."""
    for name, (overrides, steps) in FILMED.items():
        video_case(name, config(*overrides, "pretrain=none", "agent.warmup=100", "agent.memory=10000", "video.record=true"),
                   steps, repeats)  # fmt: skip


def video_case(name: str, cfg: DictConfig, steps: int, repeats: int) -> None:
    from daqn import video

    plugin = envs.plugin(cfg.env)
    game = plugin.make()
    qnet = pipeline.initial_qnetwork(cfg.env.network, cfg.semantics.init, 0, game)
    schedule = dqn_state.Schedule(steps, eval_every=steps, log_every=steps)
    film = plugin.film(cfg.eval, 0, cfg.video)

    def stepping() -> float:
        state = dqn_state.init_state(qnet, game, cfg.agent, cfg.semantics, 0)
        start = time.perf_counter()
        loop.train([loop.Seat(state, game, lambda q: {}, lambda m, s: None, 0)], cfg.agent, cfg.semantics, schedule)
        return (time.perf_counter() - start) / steps

    def filming() -> float:
        with tempfile.TemporaryDirectory() as folder, evaluating(qnet):
            start = time.perf_counter()
            film(qnet, cfg.train.steps, Path(folder))
            return time.perf_counter() - start

    step, one_film = summaries([[stepping(), filming()] for _ in range(repeats)])
    films = len(video.filmed_steps(cfg.video.at, cfg.train.steps, cfg.eval.every))
    run = step[0] * cfg.train.steps
    row(f"one film, {name} (at most {cfg.video.max_frames} frames)", one_film, "s")
    print(f"| {films} films over {cfg.train.steps:,} DQN steps ({run / 3600:.2f} h at {step[0] * 1000:.2f} ms a step), "
          f"{name} | {films * one_film[0] / run:.3%} | | goal: under 2% |", flush=True)  # fmt: skip
    film.close()


def ae(repeats: int) -> None:
    for name, overrides, shape in (
        ("RPS 120x120 (augmented)", ["env=rps"], (120, 120, 3)),
        ("Atari 88x88x4", ["env=atari"], (88, 88, 4)),
    ):
        ae_case(name, overrides, shape, repeats)


def ae_case(name: str, overrides: list[str], shape: tuple, repeats: int, images: int = 512) -> None:
    from daqn import pretraining

    cfg = config(*overrides, "autoencoder.epochs=1")
    corpus = np.random.default_rng(0).integers(0, 256, (images, *shape), dtype=np.uint8)

    def fit() -> float:
        start = time.perf_counter()
        pretraining.fit(AutoEncoding("ae"), cfg.env.network, corpus, cfg.autoencoder, 0, torch.device("cpu"), lambda m, s: None)
        return images / (time.perf_counter() - start)

    row(f"auto-encoder pretraining, {name}", timed(fit, repeats), "images/s")


def latency(repeats: int, frames: int = 200) -> None:
    import argparse as ap

    import cv2

    from daqn.camera.play import play
    from daqn.policy.files import save_policy

    cfg = config("env=rps")
    with tempfile.TemporaryDirectory() as folder:
        policy = save_policy(QNetwork(cfg.env.network, (120, 120, 3), 3), cfg.env.network, Path(folder) / "q.pt")
        video = str(Path(folder) / "camera.avi")
        writer = cv2.VideoWriter(video, cv2.VideoWriter.fourcc(*"MJPG"), 10, (640, 480))
        rng = np.random.default_rng(0)
        for _ in range(frames):
            writer.write(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8))
        writer.release()
        args = ap.Namespace(model=str(policy), tracking_uri=None, source=video, max_frames=None, save=None)

        def median_latency() -> float:
            return float(np.median([ms for _, ms in play(args)[10:]]))  # past the first frames' warm-up

        row(
            "RPS decision latency, 120x120, batch 1 (camera play)",
            timed(median_latency, repeats),
            "ms",
            "paper: 5.01 ms on a GTX Titan",
        )


def replay_bytes() -> None:
    memory = replay.make(10_000, (88, 88, 4), np.dtype(np.uint8), "uniform", 4)
    per = memory.nbytes / 10_000
    print(f"| Atari replay, bytes per transition | {per:,.0f} B | {per * 1e6 / 2**30:.2f} GiB per 1M | |", flush=True)


def sweep(seeds: int, groups: list[int]) -> None:
    """The sweep's wall time at each group size K, where its jobs' time went (each DQN run's `perf/time/<stage>`
    metrics, summed), and the verdict it reached."""
    import mlflow

    from daqn import stopwatch

    verdicts = {}
    for k in groups:
        with tempfile.TemporaryDirectory() as folder:
            store = f"sqlite:///{folder}/mlflow.db"
            command = [sys.executable, str(paths.ROOT / "run.py"), "sweeps=cartpole_paper", "-m", f"seed=range({seeds})",
                       f"launch.seeds_per_process={k}", f"tracking.uri={store}", f"hydra.sweep.dir={folder}/sweep"]  # fmt: skip
            start = time.perf_counter()
            done = subprocess.run(command, check=True, capture_output=True, text=True)
            wall = time.perf_counter() - start
            client = mlflow.MlflowClient(store)
            runs = client.search_runs([e.experiment_id for e in client.search_experiments()], "tags.stage = 'dqn'")
            # a group's runs each record their job's stopwatch (daqn/stopwatch.py counts a process): one in K counts
            spent = {name: sum(r.data.metrics.get(f"perf/time/{name}", 0.0) for r in runs) / k for name in stopwatch.STAGES}
        verdicts[k] = _verdict_printed(done.stdout)
        total = sum(spent.values())
        print(f"| CartPole paper sweep, {3 * seeds} runs, {k} seed(s) per process | {wall / 60:.1f} min | one run | "
              f"target: 6 min for 150, half of K = 1's with K > 1 |", flush=True)  # fmt: skip
        print(f"| its jobs' time, summed over {len(runs) // k} jobs | {total:.0f} s | "
              + ", ".join(f"{name} {value / total:.0%}" for name, value in spent.items()) + " | |", flush=True)  # fmt: skip
    for k, text in verdicts.items():
        print(f"\nThe verdict with {k} seed(s) per process:\n{text}", flush=True)


def _verdict_printed(stdout: str) -> str:
    """The verdict a sweep printed as it ended: from its heading to the line that says where it is logged."""
    start = stdout.rfind("Verdict on")
    end = stdout.find("The table, figures", start)
    return stdout[start:end].strip() if start >= 0 else "(no verdict printed)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--only", default="cartpole,conv,ae,latency,replay", help=f"comma list of: {', '.join(SECTIONS)}")
    parser.add_argument("--sweep-seeds", type=int, default=50)
    parser.add_argument("--seeds-per-process", default="1", help="sweep: comma list of K, the study timed at each")
    args = parser.parse_args()
    chosen = args.only.split(",")
    unknown = sorted(set(chosen) - set(SECTIONS))
    if unknown:
        parser.error(f"--only {','.join(unknown)}; valid: {', '.join(SECTIONS)}")
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), medians of {args.repeats}\n")
    print("| measure | median | range | against |\n|---|---|---|---|")
    run = {"cartpole": cartpole, "conv": conv, "levers": levers, "seeds": seeds, "lockstep": lockstep_loops, "ae": ae,
           "latency": latency, "video": videos, "generic": generic}  # fmt: skip
    for section in chosen:
        if section == "replay":
            replay_bytes()
        elif section == "sweep":
            sweep(args.sweep_seeds, [int(k) for k in args.seeds_per_process.split(",")])
        else:
            run[section](args.repeats)


if __name__ == "__main__":
    main()
