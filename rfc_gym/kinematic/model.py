"""CVAE kinematic policy of RFC's extended motion synthesis (RFC supplement, Fig. 1 / Table 3).

Given the past ``p`` state frames ``x_{t−p:t}`` (see :mod:`rfc_gym.kinematic.state`), the
decoder proposes the next ``f`` frames ``x̃_{t:t+f}`` from a latent code ``z``:

* **encoder** ``q_φ(z | x_{t−p:t}, x_{t:t+f}) = N(μ_e, diag σ_e²)``: a GRU over the past and a
  GRU over the future; an MLP on both final hidden states gives ``μ_e`` and ``log σ_e²``;
* **decoder** ``κ_ψ(x_{t:t+f} | x_{t−p:t}, z) = N(x̃_{t:t+f}, βI)``: autoregressive. A GRU cell,
  started from ``tanh(W [h_past, z])``, takes at each step its own previous output frame with
  ``h_past`` and ``z``; an MLP head predicts the change from the previous frame (residual
  prediction: frame-to-frame changes are small, so the net starts near "hold still");
* **prior** ``p(z) = N(0, I)``, used by :meth:`CVAE.sample`.

The decoder's GRU cell (``dec_cell``, a :class:`torch.nn.GRUCell` over ``[x_prev, h_past, z]``)
is evaluated with its gate equations written out, which computes the same function with less
work per frame: the ``[h_past, z]`` columns of its input weights meet the same vector at every
frame, so that part of the input projection (with ``b_ih``) is computed once per window and
each frame multiplies only the previous frame by the remaining columns; and the new hidden
state's two consumers, the next frame's recurrent projection and the head's first layer, are
one matrix product with the two weight matrices stacked. Under CPU autocast (bfloat16
training, :func:`~rfc_gym.kinematic.train.train_cvae`) these per-window weights are cast once,
not at every frame. ``tests/kinematic`` checks values and gradients against ``nn.GRUCell``.

The past GRU is shared by encoder and decoder. All of this works on **normalised** states
``(x − mean) / std``, with ``mean`` / ``std`` stored as buffers so a checkpoint carries them;
the public methods take and return states in their physical units (module ``state``).

Loss (per window, then averaged over the batch):

* reconstruction: ``‖x̂ − x̃‖² / (2β)`` summed over the ``f`` frames and ``D`` dims, where ``x̂``
  and ``x̃`` are normalised: the negative log-likelihood under ``N(x̃, βI)`` up to a constant;
* KL with tolerance ("free bits"): ``max(mean_batch KL(q ‖ N(0, I)), kl_tolerance)``. The
  tolerance is applied to the **batch mean** of the per-window KL (summed over z dims), not
  per window: while the batch's average KL is below the tolerance the KL term has zero
  gradient; above it, every window gets the ordinary KL gradient (even a window whose own KL
  is below the tolerance).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

__all__ = ["CVAEConfig", "CVAE", "cvae_loss", "kl_divergence", "MIN_STD"]

# A state dimension whose standard deviation over the data is below this (e.g. the heading-free
# rot6d's y component of the body x axis, which is identically 0) is not scaled: dividing by
# a near-zero std would turn float noise into large inputs.
MIN_STD = 1e-3


@dataclass(frozen=True)
class CVAEConfig:
    """Hyperparameters (frames are at the reference rate, 30 Hz).

    Defaults: ``past_frames=10`` (0.33 s of context: enough to fix velocities and the phase
    of a movement), ``future_frames=30`` (1 s proposed per call). ``beta`` and
    ``kl_tolerance`` follow the RFC paper; ``z_dim=128`` too. Hidden sizes are our choice:
    GRUs of 128 units and MLP heads of (300, 200) tanh units.
    """

    state_dim: int
    past_frames: int = 10
    future_frames: int = 30
    z_dim: int = 128
    hidden_size: int = 128
    mlp_sizes: tuple[int, ...] = (300, 200)
    beta: float = 10.0
    kl_tolerance: float = 10.0
    # Humanoid sizes the states were built for (0 = unknown); recorded so consumers can check.
    nq: int = 0
    nv: int = 0

    def __post_init__(self) -> None:
        for name in ("state_dim", "past_frames", "future_frames", "z_dim", "hidden_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CVAEConfig.{name} must be ≥ 1, got {getattr(self, name)}")
        if self.beta <= 0:
            raise ValueError(f"CVAEConfig.beta must be > 0, got {self.beta}")
        object.__setattr__(self, "mlp_sizes", tuple(int(s) for s in self.mlp_sizes))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mlp_sizes"] = list(d["mlp_sizes"])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "CVAEConfig":
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown CVAEConfig fields {sorted(unknown)}; valid: {sorted(known)}")
        return cls(**d)


def _mlp(n_in: int, sizes: tuple[int, ...], n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for s in sizes:
        layers += [nn.Linear(n_in, s), nn.Tanh()]
        n_in = s
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, diag e^logvar) ‖ N(0, I)) per sample, summed over the last axis (nats)."""
    return 0.5 * torch.sum(mu.pow(2) + logvar.exp() - 1.0 - logvar, dim=-1)


def cvae_loss(
    future_n: torch.Tensor,
    recon_n: torch.Tensor,
    mu: torch.Tensor,
    logvar: torch.Tensor,
    beta: float,
    kl_tolerance: float,
) -> dict[str, torch.Tensor]:
    """CVAE loss terms (module docstring) from normalised target / reconstruction
    ``(B, f, D)`` and posterior parameters ``(B, z)``.

    :returns: ``loss`` (recon + kl_term), ``recon`` (batch mean of ‖x̂ − x̃‖²/(2β)), ``kl``
        (batch mean KL, before the tolerance), ``kl_term`` (``max(kl, kl_tolerance)``).
    """
    recon = (future_n - recon_n).pow(2).sum(dim=(1, 2)).mean() / (2.0 * beta)
    kl = kl_divergence(mu, logvar).mean()
    # clamp has zero gradient below the bound: free bits on the batch mean.
    kl_term = torch.clamp(kl, min=kl_tolerance)
    return {"loss": recon + kl_term, "recon": recon, "kl": kl, "kl_term": kl_term}


class CVAE(nn.Module):
    """The CVAE. Inputs/outputs are states in physical units, shaped ``(B, frames, D)``."""

    def __init__(
        self,
        config: CVAEConfig,
        mean: np.ndarray | torch.Tensor | None = None,
        std: np.ndarray | torch.Tensor | None = None,
    ):
        super().__init__()
        self.config = config
        d, h, zd = config.state_dim, config.hidden_size, config.z_dim
        mean_t = torch.zeros(d) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
        std_t = torch.ones(d) if std is None else torch.as_tensor(std, dtype=torch.float32)
        if mean_t.shape != (d,) or std_t.shape != (d,):
            raise ValueError(f"mean/std must have shape ({d},), got {tuple(mean_t.shape)}, {tuple(std_t.shape)}")
        std_t = torch.where(std_t < MIN_STD, torch.ones_like(std_t), std_t)
        self.register_buffer("mean", mean_t.clone())
        self.register_buffer("std", std_t.clone())
        self.past_rnn = nn.GRU(d, h, batch_first=True)
        self.future_rnn = nn.GRU(d, h, batch_first=True)
        self.enc_head = _mlp(2 * h, config.mlp_sizes, 2 * zd)
        self.dec_init = nn.Linear(h + zd, h)
        self.dec_cell = nn.GRUCell(d + h + zd, h)
        self.dec_head = _mlp(h, config.mlp_sizes, d)

    # -- normalisation ----------------------------------------------------------------------
    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, x_n: torch.Tensor) -> torch.Tensor:
        return x_n * self.std + self.mean

    def _check(self, x: torch.Tensor, frames: int, what: str) -> None:
        if x.ndim != 3 or x.shape[1] != frames or x.shape[2] != self.config.state_dim:
            raise ValueError(
                f"{what} must be (batch, {frames}, {self.config.state_dim}), got {tuple(x.shape)}"
            )

    # -- network pieces (normalised space) --------------------------------------------------
    def _encode_past(self, past_n: torch.Tensor) -> torch.Tensor:
        return self.past_rnn(past_n)[1][0]

    def _posterior(self, h_past: torch.Tensor, future_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h_fut = self.future_rnn(future_n)[1][0]
        mu, logvar = self.enc_head(torch.cat([h_past, h_fut], dim=-1)).chunk(2, dim=-1)
        return mu, logvar

    def _decode_n(self, past_n: torch.Tensor, h_past: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Decoder mean (normalised), ``(B, f, D)``: the GRU cell of the module docstring."""
        d, h, f = self.config.state_dim, self.config.hidden_size, self.config.future_frames
        cell = self.dec_cell
        lins = [m for m in self.dec_head if isinstance(m, nn.Linear)]  # tanh between them
        if torch.is_autocast_enabled("cpu"):
            # Slices and concatenations of weights are not leaf tensors, so autocast would
            # cast them again at every frame: cast them once here.
            dtype = torch.get_autocast_dtype("cpu")
            cast = lambda t: t.to(dtype)  # noqa: E731
        else:
            cast = lambda t: t  # noqa: E731
        cond = torch.cat([h_past, z], dim=-1)
        hid = torch.tanh(self.dec_init(cond))
        # Input projection [x_prev, h_past, z] W_ih^T + b_ih, split into its constant part
        # (computed once) and the previous frame's part (computed per frame).
        gi_cond = cast(torch.addmm(cell.bias_ih, cond, cell.weight_ih[:, d:].t()))
        w_prev = cast(cell.weight_ih[:, :d].t())
        # h_t feeds the next frame's recurrent projection and the head's first layer.
        w_hh_head = cast(torch.cat([cell.weight_hh, lins[0].weight]).t())
        b_hh_head = cast(torch.cat([cell.bias_hh, lins[0].bias]))
        w_head0, b_head0 = cast(lins[0].weight.t()), cast(lins[0].bias)
        rest = [(cast(lin.weight.t()), cast(lin.bias)) for lin in lins[1:]]
        gh = torch.addmm(cast(cell.bias_hh), hid, cast(cell.weight_hh.t()))
        prev = past_n[:, -1]
        out = []
        for t in range(f):
            # torch.nn.GRUCell: r, u = σ(gi + gh) (reset, update); n = tanh(gi_n + r ⊙ gh_n);
            # h' = (1 − u) ⊙ n + u ⊙ h.
            gi = torch.addmm(gi_cond, prev, w_prev)
            ru = torch.sigmoid(gi[:, : 2 * h] + gh[:, : 2 * h])
            r, u = ru[:, :h], ru[:, h:]
            n = torch.tanh(gi[:, 2 * h :] + r * gh[:, 2 * h :])
            hid = n + u * (hid - n)
            if t + 1 < f:
                both = torch.addmm(b_hh_head, hid, w_hh_head)
                gh, a = both[:, : 3 * h], both[:, 3 * h :]
            else:
                a = torch.addmm(b_head0, hid, w_head0)
            for w, b in rest:
                a = torch.addmm(b, torch.tanh(a), w)
            prev = prev + a
            out.append(prev)
        return torch.stack(out, dim=1)

    # -- public API (physical units) --------------------------------------------------------
    def encode(self, past: torch.Tensor, future: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior ``(μ_e, log σ_e²)``, each ``(B, z_dim)``, of ``z`` given past and future."""
        self._check(past, self.config.past_frames, "past")
        self._check(future, self.config.future_frames, "future")
        return self._posterior(self._encode_past(self.normalize(past)), self.normalize(future))

    def decode(self, past: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Decoder mean ``x̃ (B, f, D)`` (physical units) for the past frames and codes ``z``."""
        self._check(past, self.config.past_frames, "past")
        if z.shape != (past.shape[0], self.config.z_dim):
            raise ValueError(f"z must be ({past.shape[0]}, {self.config.z_dim}), got {tuple(z.shape)}")
        past_n = self.normalize(past)
        return self.denormalize(self._decode_n(past_n, self._encode_past(past_n), z))

    def sample(self, past: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """One continuation per batch row: ``z ~ N(0, I)`` (drawn from ``generator``), then the
        decoder mean (no observation noise is added). Repeat rows of ``past`` for several
        samples of one past. :returns: ``(B, f, D)`` states in physical units."""
        self._check(past, self.config.past_frames, "past")
        z = torch.randn(
            past.shape[0], self.config.z_dim, generator=generator, dtype=past.dtype, device=past.device
        )
        return self.decode(past, z)

    def loss(
        self, past: torch.Tensor, future: torch.Tensor, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Training loss (see :func:`cvae_loss`), with the reparameterised posterior sample's
        noise drawn from ``generator``. Also returns ``recon_x`` (B, f, D), physical units."""
        self._check(past, self.config.past_frames, "past")
        self._check(future, self.config.future_frames, "future")
        past_n, future_n = self.normalize(past), self.normalize(future)
        h_past = self._encode_past(past_n)
        mu, logvar = self._posterior(h_past, future_n)
        # The KL, the sample and the loss in the states' dtype (float32 also under bfloat16 autocast).
        mu, logvar = mu.to(future_n.dtype), logvar.to(future_n.dtype)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        z = mu + eps * torch.exp(0.5 * logvar)
        recon_n = self._decode_n(past_n, h_past, z).to(future_n.dtype)
        out = cvae_loss(future_n, recon_n, mu, logvar, self.config.beta, self.config.kl_tolerance)
        out["recon_x"] = self.denormalize(recon_n)
        return out
