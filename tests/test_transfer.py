import pytest
import torch
from omegaconf import OmegaConf

from daqn.errors import ConfigError
from daqn.nets import AutoEncoder, QNetwork, weighted_layers
from daqn.transfer import Transfer
from tests.conftest import make_cfg


def pair(network):
    torch.manual_seed(0)
    ae = AutoEncoder(network, (4,))
    torch.manual_seed(1)
    return ae, QNetwork(network, (4,), 2)


def transfer(depth, freeze=False):
    return OmegaConf.create({"depth": depth, "freeze": freeze})


def snapshot(module):
    return {k: v.clone() for k, v in module.state_dict().items()}


@pytest.mark.parametrize("depth, copied", [("all", [0, 1, 2]), (1, [0]), (2, [0, 1]), (0, [])])
def test_copies_exactly_the_first_depth_layers_and_never_the_head(depth, copied):
    ae, qnet = pair(make_cfg().env.network)
    before = snapshot(qnet)
    names = Transfer.of(transfer(depth), qnet.encoder).copy(ae.encoder, qnet.encoder)
    assert names == [f"encoder.{i}" for i in copied]
    after = qnet.state_dict()
    source = ae.encoder.state_dict()
    for key, value in after.items():
        layer = int(key.split(".")[1]) if key.startswith("encoder.") else None
        if layer in copied:
            torch.testing.assert_close(value, source[key.removeprefix("encoder.")])
        else:  # untouched: later encoder layers and the randomly initialised head
            torch.testing.assert_close(value, before[key])
            if key.startswith("encoder."):
                assert not torch.equal(value, source[key.removeprefix("encoder.")])


def test_conv_encoder_counts_only_weighted_layers():
    network = OmegaConf.create(
        {
            "input_scale": 1 / 255,
            "decoder_output": "sigmoid",
            "encoder": [
                {"kind": "conv", "filters": 4, "kernel": 3, "padding": 1},
                {"kind": "maxpool", "size": 2},
                {"kind": "conv", "filters": 4, "kernel": 3, "padding": 1},
                {"kind": "dense", "units": 8},
            ],
        }
    )
    torch.manual_seed(0)
    ae = AutoEncoder(network, (8, 8, 3))
    qnet = QNetwork(network, (8, 8, 3), 3)
    assert weighted_layers(qnet.encoder) == [0, 2, 4]  # conv, conv, dense (pool and flatten carry no weights)
    assert Transfer.of(transfer(2), qnet.encoder).copy(ae.encoder, qnet.encoder) == ["encoder.0", "encoder.2"]
    assert not torch.equal(qnet.encoder[4][0].weight, ae.encoder[4][0].weight)


def test_freeze_stops_gradients_of_copied_layers_only():
    ae, qnet = pair(make_cfg().env.network)
    Transfer.of(transfer(1, freeze=True), qnet.encoder).copy(ae.encoder, qnet.encoder)
    assert not any(p.requires_grad for p in qnet.encoder[0].parameters())
    assert all(p.requires_grad for p in qnet.encoder[1].parameters())
    assert all(p.requires_grad for p in qnet.head.parameters())


@pytest.mark.parametrize("depth", [4, -1, "first", 1.5])
def test_bad_depth_names_the_valid_range(depth):
    _, qnet = pair(make_cfg().env.network)
    with pytest.raises(ConfigError, match=r"'all' or an integer 0\.\.3"):
        Transfer.of(transfer(depth), qnet.encoder)
