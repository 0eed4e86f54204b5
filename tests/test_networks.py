import math

import pytest
import torch

from econav.training.networks import DuelingQNetwork, HadamardAttention, MlpQNetwork, make_network


def test_attention_shapes_and_softmax_axis():
    torch.manual_seed(0)
    att = HadamardAttention(d_in=8, d_attn=32, heads=4)
    x = torch.randn(5, 8)
    a = att.weights(x)
    assert a.shape == (5, 4, 8)  # batch, heads, d_head = 32 / 4
    torch.testing.assert_close(a.sum(dim=-1), torch.ones(5, 4))  # softmax over each head's features
    assert not torch.allclose(a.sum(dim=1), torch.ones(5, 8))  # not over the heads
    assert att(x).shape == (5, 8)


def test_attention_matches_eqs_21_to_24_written_out():
    torch.manual_seed(1)
    att = HadamardAttention(d_in=6, d_attn=4, heads=2)
    x = torch.randn(3, 6)
    q, k, v = x @ att.w_q.weight.T, x @ att.w_k.weight.T, x @ att.w_v.weight.T
    z = []
    for i in range(2):  # per head, element-wise
        s = slice(2 * i, 2 * i + 2)
        a = torch.softmax(q[:, s] * k[:, s] / math.sqrt(2), dim=-1)
        z.append(a * v[:, s])
    expected = torch.layer_norm(
        torch.cat(z, dim=1) @ att.w_o.weight.T + att.w_o.bias + x, (6,), att.norm.weight, att.norm.bias
    )
    torch.testing.assert_close(att(x), expected)


def test_dueling_aggregation_centres_the_advantages():
    torch.manual_seed(2)
    net = DuelingQNetwork(8, 6, hidden=32)
    obs = torch.randn(7, 8)
    h = net.trunk(obs)
    v, a = net.value(h), net.advantage(h)
    q = net(obs)
    torch.testing.assert_close(q, v + a - a.mean(dim=1, keepdim=True))
    torch.testing.assert_close(q.mean(dim=1, keepdim=True), v)  # mean over actions of Q is V


def test_ad_dueling_has_attention_at_the_input_and_in_both_branches():
    net = make_network(8, 6, dueling=True, attention=True, hidden=64, d_attn=32, heads=4)
    assert isinstance(net.input_attention, HadamardAttention)
    assert isinstance(net.value[0], HadamardAttention) and isinstance(net.advantage[0], HadamardAttention)
    assert net(torch.rand(4, 8)).shape == (4, 6)
    plain = make_network(8, 6, dueling=False, attention=False, hidden=64, d_attn=32, heads=4)
    assert isinstance(plain, MlpQNetwork)
    with pytest.raises(ValueError, match="divisible"):
        HadamardAttention(8, 30, 4)
    with pytest.raises(ValueError, match="dueling"):
        make_network(8, 6, dueling=False, attention=True, hidden=64, d_attn=32, heads=4)
