"""Seeds are independent trials and methods of one seed are paired: same start, same evaluation."""

import uuid

import pytest
import torch

from daqn import envs, pipeline
from daqn.evaluate import episode_seeds
from tests.conftest import TINY, make_cfg


def test_every_training_seed_evaluates_on_its_own_disjoint_block():
    blocks = [set(episode_seeds(seed, 100, 10_000)) for seed in range(50)]
    assert all(len(b) == 100 for b in blocks)
    assert len(set().union(*blocks)) == 50 * 100  # no episode shared between seeds


def evaluation_seeds(*overrides):
    cfg = make_cfg(*overrides)
    return envs.plugin(cfg.env).evaluator(cfg.eval, cfg.seed).seeds


def test_every_method_of_a_seed_evaluates_on_the_same_episodes():
    seeds = {
        (pretrain, transfer): evaluation_seeds(f"pretrain={pretrain}", f"transfer={transfer}", "seed=4")
        for pretrain, transfer in [("none", "all"), ("all", "all"), ("all", "first")]
    }
    assert len({tuple(s) for s in seeds.values()}) == 1
    assert seeds[("none", "all")] != evaluation_seeds("seed=5")


def test_every_method_of_a_seed_starts_from_the_same_q_network():
    def initial(*overrides):
        cfg = make_cfg(*overrides)
        return pipeline.initial_qnetwork(cfg.env.network, cfg.semantics.init, cfg.seed, envs.plugin(cfg.env).make()).state_dict()

    dqn, daqn, first = initial("pretrain=none", "seed=2"), initial("pretrain=all", "seed=2"), initial("transfer=first", "seed=2")
    for key in dqn:
        assert torch.equal(dqn[key], daqn[key]) and torch.equal(dqn[key], first[key])
    other_seed = initial("pretrain=none", "seed=3")
    assert not torch.equal(dqn["head.weight"], other_seed["head.weight"])
    assert not dqn["head.bias"].any()  # keras_rl semantics: Keras' zero biases
    assert initial("pretrain=none", "seed=2", "semantics=standard")["head.bias"].any()


@pytest.mark.integration
def test_pretraining_leaves_the_fresh_head_of_a_seed_unchanged(store, monkeypatch):
    """Through the real pipeline: the Q head DQN starts from is the same with and without an auto-encoder."""
    heads = []
    original = pipeline.init_state
    monkeypatch.setattr(
        pipeline,
        "init_state",
        lambda qnet, *a, **k: (heads.append({k: v.clone() for k, v in qnet.head.state_dict().items()}), original(qnet, *a, **k))[
            1
        ],
    )
    experiment = f"test-pairing-{uuid.uuid4().hex[:8]}"
    for pretrain in ("none", "all"):
        pipeline.run_job(
            make_cfg(*TINY, f"pretrain={pretrain}", "seed=2", f"tracking.uri={store}", f"tracking.experiment={experiment}")
        )
    assert len(heads) == 2 and all(torch.equal(heads[0][k], heads[1][k]) for k in heads[0])
