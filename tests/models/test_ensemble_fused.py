"""The fused no-grad bf16 pass (`models.ensemble`): taken where it should be, and the same bits as
the batched pass, so that CRR and BCQ train to the same weights with it as without it."""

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
    for layer in net.layers[:-1]:
        x = layer(x).relu_()
    return net.layers[-1](x)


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


def test_fused_pass_only_without_gradients_under_bf16_on_many_rows():
    x = torch.randn(2, ensemble.FUSED_MIN_ROWS, 9)
    with torch.no_grad():
        assert not ensemble._fused(x)  # fp32
        with torch.autocast(**BF16):
            assert not ensemble._fused(x[:, :-1])  # too few rows
            assert ensemble._fused(x) == (ensemble._linear_pointwise() is not None)
    with torch.autocast(**BF16):
        assert not ensemble._fused(x)  # gradients wanted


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
