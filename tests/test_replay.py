import numpy as np
import pytest
import torch

from daqn.dqn.replay import ReplayMemory

CPU = torch.device("cpu")


def filled(capacity, n, sampling, padding_every=None):
    """A memory whose entry i holds action i (and next_obs i + 1); every `padding_every`-th entry is padding."""
    memory = ReplayMemory(capacity, (1,), np.float32, sampling)
    for i in range(n):
        if padding_every and i % padding_every == padding_every - 1:
            memory.add_padding()
        else:
            memory.add(np.full(1, i), i, float(i), np.full(1, i + 1), terminal=False)
    return memory


def test_ring_buffer_overwrites_oldest_and_keeps_dtype():
    memory = ReplayMemory(3, (2, 2), np.uint8)
    for i in range(5):
        memory.add(np.full((2, 2), i), i, float(i), np.full((2, 2), i + 1), terminal=i == 4)
    assert len(memory) == 3
    assert sorted(memory.action.tolist()) == [2, 3, 4]
    batch = memory.sample(64, np.random.default_rng(0), CPU)
    assert batch.obs.dtype == torch.uint8
    assert set(batch.action.tolist()) == {2, 3, 4}  # uniform: the newest entry too
    torch.testing.assert_close(batch.next_obs[:, 0, 0].long(), batch.action + 1)
    torch.testing.assert_close(batch.terminal, (batch.action == 4).float())


@pytest.mark.parametrize("capacity, n", [(100, 60), (40, 130)])  # partly filled, and wrapped around
def test_keras_rl_sampling_is_without_replacement_and_never_the_newest(capacity, n):
    memory, rng = filled(capacity, n, "keras_rl"), np.random.default_rng(0)
    stored = set(range(n - min(capacity, n), n))
    seen = set()
    for _ in range(200):
        actions = memory.sample(32, rng, CPU).action.tolist()
        assert len(set(actions)) == 32  # no repeats
        seen |= set(actions)
    assert seen == stored - {n - 1}  # everything stored but the newest, whose next state keras-rl lacks


def test_small_keras_rl_memory_falls_back_to_drawing_with_replacement():
    actions = filled(10, 5, "keras_rl").sample(32, np.random.default_rng(0), CPU).action.tolist()
    assert set(actions) == {0, 1, 2, 3}


@pytest.mark.parametrize("sampling", ["keras_rl", "uniform"])
def test_padding_takes_a_slot_and_is_never_sampled(sampling):
    memory, rng = filled(10, 30, sampling, padding_every=2), np.random.default_rng(1)
    assert len(memory) == 10 and memory.padding.sum() == 5  # half of the capacity is padding, as in keras-rl on RPS
    actions = np.concatenate([memory.sample(8, rng, CPU).action.numpy() for _ in range(100)])
    assert set(actions.tolist()) <= {20, 22, 24, 26, 28}  # real entries only (odd ones are padding)


def test_unknown_sampling_rule_names_the_valid_ones():
    with pytest.raises(ValueError, match="semantics.sampling='per'; valid: keras_rl, uniform"):
        ReplayMemory(4, (1,), np.float32, "per")


def test_state_dict_round_trip():
    memory = filled(4, 6, "keras_rl", padding_every=3)
    restored = ReplayMemory(4, (1,), np.float32, "keras_rl")
    restored.load_state_dict(memory.state_dict())
    assert restored.cursor == memory.cursor and len(restored) == len(memory)
    np.testing.assert_array_equal(restored.obs, memory.obs)
    np.testing.assert_array_equal(restored.padding, memory.padding)
    a = memory.sample(8, np.random.default_rng(1), CPU)
    b = restored.sample(8, np.random.default_rng(1), CPU)
    for field_a, field_b in zip(a, b, strict=True):
        torch.testing.assert_close(field_a, field_b)
