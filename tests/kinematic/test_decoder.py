"""The CVAE decoder's written-out GRU cell against an independent reference: a fresh
``torch.nn.GRUCell`` with the decoder's weights copied into it, fed ``[x_prev, h_past, z]`` at
every frame, followed by copies of the decoder's head. Values and gradients, float64 and
float32, and the bfloat16 autocast path."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from rfc_gym.kinematic.model import CVAE, CVAEConfig

torch.set_num_threads(1)  # the test machine is shared

D, P, F, Z, H = 13, 4, 7, 5, 8


def _model(mlp_sizes: tuple[int, ...], dtype: torch.dtype, seed: int = 0) -> CVAE:
    torch.manual_seed(seed)
    cfg = CVAEConfig(state_dim=D, past_frames=P, future_frames=F, z_dim=Z, hidden_size=H, mlp_sizes=mlp_sizes)
    model = CVAE(cfg).to(dtype)
    with torch.no_grad():  # non-trivial biases and gates far from 0.5
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return model


class _Reference(nn.Module):
    """The decoder as a plain per-frame loop over nn.GRUCell([x_prev, h_past, z])."""

    def __init__(self, model: CVAE):
        super().__init__()
        self.cell = nn.GRUCell(D + H + Z, H).to(model.dec_cell.weight_ih.dtype)
        self.cell.load_state_dict(model.dec_cell.state_dict())
        self.init = copy.deepcopy(model.dec_init)
        self.head = copy.deepcopy(model.dec_head)

    def forward(self, past_n: torch.Tensor, h_past: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        cond = torch.cat([h_past, z], dim=-1)
        hid = torch.tanh(self.init(cond))
        prev, out = past_n[:, -1], []
        for _ in range(F):
            hid = self.cell(torch.cat([prev, cond], dim=-1), hid)
            prev = prev + self.head(hid)
            out.append(prev)
        return torch.stack(out, dim=1)


def _inputs(dtype: torch.dtype, batch: int = 6, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(shape, generator=g, dtype=dtype, requires_grad=True)
            for shape in ((batch, P, D), (batch, H), (batch, Z))]


def _named_grads(module_pairs, inputs, out_fn, weight):
    """Gradients of Σ weight·out w.r.t. the inputs and every parameter, keyed by reference name."""
    out = out_fn(*inputs)
    params = {name: p for prefix, mod in module_pairs for name, p in
              ((f"{prefix}.{n}", p) for n, p in mod.named_parameters())}
    grads = torch.autograd.grad((out * weight).sum(), [*inputs, *params.values()])
    return out, dict(zip(["past_n", "h_past", "z", *params], grads))


@pytest.mark.parametrize("mlp_sizes", [(), (11,), (11, 9)])
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 2e-5)])
def test_decoder_matches_grucell_reference(mlp_sizes, dtype, tol):
    model = _model(mlp_sizes, dtype)
    ref = _Reference(model)
    inputs = _inputs(dtype)
    weight = torch.randn(6, F, D, generator=torch.Generator().manual_seed(2), dtype=dtype)
    mine, g_mine = _named_grads(
        [("cell", model.dec_cell), ("init", model.dec_init), ("head", model.dec_head)],
        inputs, model._decode_n, weight)
    theirs, g_ref = _named_grads(
        [("cell", ref.cell), ("init", ref.init), ("head", ref.head)], inputs, ref, weight)
    torch.testing.assert_close(mine, theirs, rtol=tol, atol=tol)
    assert g_mine.keys() == g_ref.keys() and len(g_ref) == 3 + 4 + 2 + 2 * (len(mlp_sizes) + 1)
    for name in g_ref:
        scale = float(g_ref[name].abs().max())
        torch.testing.assert_close(g_mine[name], g_ref[name], rtol=tol, atol=tol * max(scale, 1.0), msg=name)


def test_public_decode_matches_reference():
    """decode() in physical units: normalise, decode, denormalise around the same reference."""
    torch.manual_seed(0)
    cfg = CVAEConfig(state_dim=D, past_frames=P, future_frames=F, z_dim=Z, hidden_size=H, mlp_sizes=(11,))
    model = CVAE(cfg, mean=torch.randn(D), std=torch.rand(D) + 0.5)
    past, z = torch.randn(3, P, D), torch.randn(3, Z)
    ref = _Reference(model)
    past_n = model.normalize(past)
    expected = model.denormalize(ref(past_n, model._encode_past(past_n), z))
    torch.testing.assert_close(model.decode(past, z), expected, rtol=2e-5, atol=2e-5)


def test_bfloat16_autocast_decoder_stays_close():
    """Under CPU autocast the decoder runs its products in bfloat16 and returns float32 frames
    near the float32 result (bfloat16 keeps ~3 significant digits)."""
    model = _model((11, 9), torch.float32)
    past_n, h_past, z = (t.detach() for t in _inputs(torch.float32))
    with torch.no_grad():
        exact = model._decode_n(past_n, h_past, z)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model._decode_n(past_n, h_past, z)
    assert low.dtype == torch.float32
    err = float((low - exact).abs().max())
    assert 0 < err < 0.05 * float(exact.abs().max()), err
