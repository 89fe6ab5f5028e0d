import numpy as np
import torch

from daqn.dqn.replay import ReplayMemory


def test_ring_buffer_overwrites_oldest_and_keeps_dtype():
    memory = ReplayMemory(3, (2, 2), np.uint8)
    for i in range(5):
        memory.add(np.full((2, 2), i), i, float(i), np.full((2, 2), i + 1), terminated=i == 4)
    assert len(memory) == 3
    assert sorted(memory.action.tolist()) == [2, 3, 4]
    batch = memory.sample(64, np.random.default_rng(0), torch.device("cpu"))
    assert batch["obs"].dtype == torch.uint8
    assert set(batch["action"].tolist()) <= {2, 3, 4}
    torch.testing.assert_close(batch["next_obs"][:, 0, 0].long(), batch["action"] + 1)
    torch.testing.assert_close(batch["terminal"], (batch["action"] == 4).float())


def test_state_dict_round_trip():
    memory = ReplayMemory(4, (3,), np.float32)
    for i in range(6):
        memory.add(np.full(3, i), i % 2, -i, np.full(3, i + 1), False)
    restored = ReplayMemory(4, (3,), np.float32)
    restored.load_state_dict(memory.state_dict())
    assert restored.cursor == memory.cursor and len(restored) == len(memory)
    np.testing.assert_array_equal(restored.obs, memory.obs)
    a = memory.sample(8, np.random.default_rng(1), torch.device("cpu"))
    b = restored.sample(8, np.random.default_rng(1), torch.device("cpu"))
    for key in a:
        torch.testing.assert_close(a[key], b[key])
