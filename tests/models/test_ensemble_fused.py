"""The member-by-member no-grad pass (`models.ensemble`): taken where it should be; in bf16 (the
fused op) the same bits as the batched pass, so that CRR and BCQ train to the same weights with it as
without it; in fp32 (`addmm`) the batched pass to fp32 rounding, each member still its lone run."""

from __future__ import annotations

import pytest
import torch

from models import ensemble
from models.bcq import BCQ, BCQConfig
from models.crr import CRR, CRRConfig
from models.ensemble import EnsembleMLP
from models.inputs import NetworkInput
from pipelines import features as F

BF16 = dict(device_type="cpu", dtype=torch.bfloat16)


def _net(members: int, d_in: int, d_out: int, hidden: tuple[int, ...]) -> EnsembleMLP:
    net = EnsembleMLP(members, d_in, d_out, hidden).requires_grad_(False)
    for e in range(members):
        net.reset_member(e, torch.Generator().manual_seed(e))
    return net


def _batched(net: EnsembleMLP, x: torch.Tensor) -> torch.Tensor:
    """The reference: every layer one batched `baddbmm`."""
    for layer in net.layers[:-1]:
        x = torch.baddbmm(layer.bias, x, layer.weight).relu_()
    last = net.layers[-1]
    return torch.baddbmm(last.bias, x, last.weight)


def test_the_fused_op_is_found_on_a_cpu_with_bf16():
    if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        pytest.skip("this CPU has no bf16 oneDNN kernels: the batched pass is kept")
    assert ensemble._linear_pointwise() is not None


@pytest.mark.parametrize("members,hidden,d_out,rows", [(6, (256, 256), 1, 2560), (10, (256, 256), 2, 1280),
                                                       (4, (64,), 1, 1024), (3, (32, 32), 1, 1500)])
def test_fused_pass_gives_the_batched_pass_bits(members, hidden, d_out, rows):
    if ensemble._linear_pointwise() is None:
        pytest.skip("no fused op here")
    net = _net(members, 9, d_out, hidden)
    x = torch.randn(members, rows, 9, generator=torch.Generator().manual_seed(1))
    with torch.no_grad(), torch.autocast(**BF16):
        assert ensemble._fused(x)
        fused, batched = net(x), _batched(net, x)
    assert fused.dtype == batched.dtype == torch.bfloat16
    assert torch.equal(fused, batched)


def test_fused_pass_only_without_gradients_on_many_rows():
    x = torch.randn(2, ensemble.FUSED_MIN_ROWS, 9)
    with torch.no_grad():
        assert ensemble._fused(x) and not ensemble._fused(x[:, :-1])  # fp32: always there (addmm)
        assert not ensemble._fused(x.double())
        with torch.autocast(**BF16):
            assert not ensemble._fused(x[:, :-1])  # too few rows
            assert ensemble._fused(x) == (ensemble._linear_pointwise() is not None)
    with torch.autocast(**BF16):
        assert not ensemble._fused(x)  # gradients wanted
    assert not ensemble._fused(x)


@pytest.mark.parametrize("members,hidden,d_out,rows", [(6, (256, 256), 1, 2560), (3, (32, 32), 2, 1500)])
def test_fp32_member_pass_is_the_batched_pass_to_rounding(members, hidden, d_out, rows):
    net = _net(members, 9, d_out, hidden)
    x = torch.randn(members, rows, 9, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        by_member, batched = net(x), _batched(net, x)
    assert by_member.dtype == batched.dtype == torch.float32 and by_member.shape == batched.shape
    torch.testing.assert_close(by_member, batched, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("cls,config", [(CRR, CRRConfig), (BCQ, BCQConfig)])
def test_fp32_ensembles_on_the_member_pass_are_their_lone_members(cls, config):
    """Batch 256: CRR's advantage pass (5 × 256 rows) and BCQ's target (10 × 256) take the member
    pass; member 1 of the pair trains as seed 9 alone."""
    from tests.models.test_algorithms import INPUTS, bandit

    data, states = bandit(seed=3, terminal_share=0.5), torch.randn(40, len(F.STATE_NAMES)).numpy()
    assert ensemble.fuses(5 * 256, torch.device("cpu"), "fp32")
    both = cls(config(seeds=(4, 9), hidden=(32, 32), batch_size=256), INPUTS)
    both.fit(data, 6)
    alone = cls(config(seeds=(9,), hidden=(32, 32), batch_size=256), INPUTS)
    alone.fit(data, 6)
    torch.testing.assert_close(torch.from_numpy(alone.act(states, member=0)), torch.from_numpy(both.act(states)[1]),
                               rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("cls,config", [(CRR, CRRConfig), (BCQ, BCQConfig)])
def test_updates_train_the_same_weights_with_and_without_the_fused_pass(cls, config, monkeypatch):
    if ensemble._linear_pointwise() is None:
        pytest.skip("no fused op here")
    d = 7
    inputs = NetworkInput(tuple(F.STATE_NAMES[:d]), (0.0,) * d, (1.0,) * d, None, (0.0,) * d, (1.0,) * d)

    def trained() -> dict[str, torch.Tensor]:
        model = cls(config(seeds=(0, 1), hidden=(64, 64)), inputs, precision="bf16")
        g = torch.Generator().manual_seed(3)
        for _ in range(5):
            s, s2 = torch.randn(2, 256, d, generator=g), torch.randn(2, 256, d, generator=g)
            model.update(s, torch.rand(2, 256, 1, generator=g) * 2 - 1, torch.randn(2, 256, generator=g), s2,
                         torch.zeros(2, 256))
        return {f"{n}.{k}": v.clone() for n, m in model.modules().items() for k, v in m.state_dict().items()}

    with_fused = trained()
    monkeypatch.setattr(ensemble, "FUSED_MIN_ROWS", 10**9)
    without = trained()
    assert with_fused.keys() == without.keys()
    for k in with_fused:
        assert torch.equal(with_fused[k], without[k]), k


def test_a_one_output_layer_by_member_is_the_batched_layer_and_each_member_alone():
    """The fp32 one-output layer goes member by member with gradients too: its values and the
    gradients of weights, biases and input are the batched kernel's to rounding, and member e's are
    bit for bit what the same member computes alone (a lone seed is an ensemble of one)."""
    g = torch.Generator().manual_seed(5)
    net = EnsembleMLP(4, 9, 1, (32, 32))
    for e in range(4):
        net.reset_member(e, torch.Generator().manual_seed(e))
    x = torch.randn(4, 50, 9, generator=g)

    def pass_and_grads(module: EnsembleMLP, inp: torch.Tensor, run) -> list[torch.Tensor]:
        inp = inp.clone().requires_grad_()
        out = run(module, inp)
        out.square().sum().backward()
        grads = [out.detach(), inp.grad] + [p.grad.clone() for p in module.parameters()]
        module.zero_grad(set_to_none=True)
        return grads

    by_member = pass_and_grads(net, x, EnsembleMLP.forward)
    batched = pass_and_grads(net, x, _batched)
    for ours, ref in zip(by_member, batched):
        torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-6)
    lone = EnsembleMLP(1, 9, 1, (32, 32))
    lone.load_state_dict({k: v[2:3] for k, v in net.state_dict().items()})
    for ours, alone in zip(by_member, pass_and_grads(lone, x[2:3], EnsembleMLP.forward)):
        assert torch.equal(ours[2:3], alone)
    with torch.autocast(**BF16):  # under bf16 autocast the layer stays batched, as validated on the Xeon
        assert ensemble._linear(x, net.layers[-1].weight[:, :9], net.layers[-1].bias).grad_fn.name() == "BaddbmmBackward0"


def test_a_frozen_pass_sends_the_gradient_to_its_input_only():
    """`forward_every(frozen=True)`, an actor's loss through its critic: the same values and input
    gradient as the pass through the weights, and no gradient into the weights."""
    net = EnsembleMLP(4, 9, 1, (16, 16))
    for e in range(4):
        net.reset_member(e, torch.Generator().manual_seed(e))
    x = torch.randn(2, 30, 9, generator=torch.Generator().manual_seed(2))
    grads = []
    for frozen in (False, True):
        xi = x.clone().requires_grad_()
        out = net.forward_every(xi, 0, 2, frozen=frozen)
        out.square().sum().backward()
        grads.append((out.detach(), xi.grad))
        assert all((p.grad is None) == frozen for p in net.parameters())
        net.zero_grad(set_to_none=True)
    assert torch.equal(grads[0][0], grads[1][0]) and torch.equal(grads[0][1], grads[1][1])
