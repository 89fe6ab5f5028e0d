import math

import pytest
import torch
from omegaconf import OmegaConf

from daqn.errors import ConfigError
from daqn.nets import AutoEncoder, QNetwork, initialise
from tests.conftest import make_cfg

NATURE_CNN = [
    {"kind": "conv", "filters": 8, "kernel": 8, "stride": 4},
    {"kind": "conv", "filters": 8, "kernel": 4, "stride": 2},
    {"kind": "conv", "filters": 8, "kernel": 3, "stride": 1},
    {"kind": "dense", "units": 16},
]
POOLED = [
    {"kind": "conv", "filters": 4, "kernel": 3, "padding": 1},
    {"kind": "maxpool", "size": 2},
    {"kind": "conv", "filters": 4, "kernel": 3, "padding": 1},
    {"kind": "maxpool", "size": 2},
    {"kind": "dense", "units": 8},
]


def network(encoder, output="sigmoid"):
    return OmegaConf.create({"input_scale": 1 / 255, "decoder_output": output, "encoder": encoder})


@pytest.mark.parametrize("encoder, obs_shape", [(NATURE_CNN, (88, 88, 4)), (POOLED, (63, 63, 3)), (POOLED, (64, 64, 3))])
def test_decoder_mirrors_encoder_to_the_exact_input_shape(encoder, obs_shape):
    ae = AutoEncoder(network(encoder), obs_shape)
    obs = torch.randint(0, 256, (2, *obs_shape), dtype=torch.uint8)
    x = ae.preprocess(obs)
    assert x.shape == (2, obs_shape[2], obs_shape[0], obs_shape[1]) and x.max() <= 1.0
    recon = ae(x)
    assert recon.shape == x.shape and recon.min() >= 0.0 and recon.max() <= 1.0


def test_q_network_and_auto_encoder_share_the_encoder_layout():
    ae, qnet = AutoEncoder(network(POOLED), (64, 64, 3)), QNetwork(network(POOLED), (64, 64, 3), 3)
    assert {k: v.shape for k, v in ae.encoder.state_dict().items()} == {k: v.shape for k, v in qnet.encoder.state_dict().items()}
    assert qnet(torch.zeros(5, 64, 64, 3, dtype=torch.uint8)).shape == (5, 3)


def test_bad_specs_name_valid_choices():
    with pytest.raises(ConfigError, match="dense, conv, maxpool, dropout, flatten"):
        QNetwork(network([{"kind": "lstm"}]), (4,), 2)
    with pytest.raises(ConfigError, match="linear, sigmoid"):
        AutoEncoder(network([{"kind": "dense", "units": 3}], output="tanh"), (4,))
    with pytest.raises(ConfigError, match="no weighted layer"):
        QNetwork(network([]), (4,), 2)


def test_saved_policy_rebuilds_the_same_q_values(tmp_path):
    from daqn.policy.files import load_policy, save_policy

    qnet = QNetwork(network(POOLED), (64, 64, 3), 3)
    restored = load_policy(save_policy(qnet, network(POOLED), tmp_path / "q.pt"))
    obs = torch.randint(0, 256, (4, 64, 64, 3), dtype=torch.uint8)
    assert restored.obs_shape == (64, 64, 3)
    torch.testing.assert_close(restored(obs), qnet.eval()(obs))


@pytest.mark.parametrize(
    "layer, fans",
    [
        (torch.nn.Linear(16, 3), (16, 3)),
        (torch.nn.Conv2d(3, 16, 5), (3 * 25, 16 * 25)),  # Keras counts the kernel area in both fans
        (torch.nn.ConvTranspose2d(16, 3, 5), (16 * 25, 3 * 25)),
    ],
)
def test_keras_init_is_glorot_uniform_with_zero_biases(layer, fans):
    torch.manual_seed(0)
    module = initialise(torch.nn.Sequential(layer), "keras")
    bound = math.sqrt(6 / sum(fans))
    weight = module[0].weight.detach()
    assert weight.abs().max() <= bound and weight.abs().max() > 0.95 * bound
    assert weight.std().item() == pytest.approx(bound / math.sqrt(3), rel=0.1)  # uniform(-b, b) has std b/sqrt(3)
    assert not module[0].bias.any()


def test_torch_init_keeps_pytorch_defaults_and_bad_scheme_is_named():
    torch.manual_seed(0)
    layer = torch.nn.Linear(16, 3)
    before = layer.weight.detach().clone()
    initialise(layer, "torch")
    assert torch.equal(layer.weight, before) and layer.bias.any()
    with pytest.raises(ConfigError, match="semantics.init='he'; valid: keras, torch"):
        initialise(layer, "he")


def test_evaluating_switches_only_networks_whose_layers_depend_on_the_mode():
    from daqn.nets import evaluating

    cfg = make_cfg("env=rps")
    plain = QNetwork(cfg.env.network, (120, 120, 3), 3)
    with evaluating(plain):
        assert plain.training  # conv, pool, dense, ReLU: the same either way, so no walk over its modules
    dropout = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.Dropout(0.5))
    with evaluating(dropout):
        assert not dropout.training and not dropout[1].training
    assert dropout.training


def test_the_up_sampling_decoder_mirrors_the_same_encoder_back_to_the_input_size():
    from torch import nn

    shapes = []
    for decoder in ("transposed", "upsample"):
        network = make_cfg("env=atari", f"env.network.decoder={decoder}").env.network
        ae = AutoEncoder(network, (88, 88, 4))
        kinds = {type(m) for m in ae.decoder.modules()}
        assert (nn.ConvTranspose2d in kinds) == (decoder == "transposed") and (nn.Upsample in kinds) == (decoder == "upsample")
        shapes.append((tuple(ae(torch.rand(2, 4, 88, 88)).shape), [p.shape for p in ae.encoder.parameters()]))
    assert shapes[0] == shapes[1] and shapes[0][0] == (2, 4, 88, 88)  # same encoder (transfer unchanged), same output


def test_same_padding_keeps_keras_sizes_and_both_decoders_restore_the_input():
    from daqn.nets import build_encoder

    atari = make_cfg("env=atari", "env.network.padding=same").env.network
    _, shapes = build_encoder(atari.encoder, (4, 88, 88), atari.padding)
    assert [s[1:] for s in shapes[1:4]] == [(22, 22), (11, 11), (11, 11)]  # ceil(size / stride), as Keras
    # An odd size needs Keras' odd pixel at the bottom/right; both decoders still give the input back.
    for decoder in ("transposed", "upsample"):
        network = make_cfg("env=atari", "env.network.padding=same", f"env.network.decoder={decoder}").env.network
        ae = AutoEncoder(network, (87, 85, 4))
        assert tuple(ae(torch.rand(2, 4, 87, 85)).shape) == (2, 4, 87, 85)
        qnet = QNetwork(network, (87, 85, 4), 4)
        qnet.encoder.load_state_dict(ae.encoder.state_dict())  # the same layers: transfer copies them
        padded = ae.encoder[0][0](torch.ones(1, 4, 87, 85))
        assert padded.shape[-2:] == (87 + 5, 85 + 7) and padded[0, 0, -3:, -4:].sum() == 0  # 2 rows/3 cols after
    with pytest.raises(ConfigError, match="env.network.padding='wide'; valid: valid, same"):
        QNetwork(make_cfg("env=atari", "env.network.padding=wide").env.network, (88, 88, 4), 4)
