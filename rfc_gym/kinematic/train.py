"""Training and loading of the CVAE kinematic policy (:mod:`rfc_gym.kinematic.model`).

Schedule (RFC): Adam at ``lr`` for ``lr_fixed_epochs`` epochs, then linearly decayed to 0 over
``lr_decay_epochs`` more (``LambdaLR``, stepped once per epoch). One epoch is
``windows_per_epoch`` windows drawn at random (:class:`~rfc_gym.kinematic.dataset.WindowSampler`).

Compute dtype (``compute_dtype``): ``"bfloat16"`` runs each training step's forward pass under
``torch.autocast`` (CPU, bfloat16): the matrix products multiply in bfloat16 with float32
accumulation and the activations between them (GRU gates and hidden states, MLP layers) are
bfloat16, while the weights, their gradients, the Adam state, the decoder's running output
frame, the KL and the losses stay float32. On CPUs with native bfloat16 kernels (AVX512-BF16, AMX) a step
takes less than half its float32 time (``benchmarks/cvae_speed.py`` measures it); elsewhere
bfloat16 is emulated and slower, which is why ``"auto"`` (the default) picks bfloat16 only
where oneDNN reports native support.
``"float32"`` keeps every step in float32. Held-out evaluation always runs in float32, so its
numbers compare across compute dtypes.

Output directory layout::

    OUT/cvae.pt          latest checkpoint (atomic; every ``checkpoint_every`` epochs and at the end)
    OUT/tensorboard/     TensorBoard scalars: train/loss, train/recon, train/kl, train/lr,
                         heldout/recon (when there is a held-out split)

A checkpoint holds the model config, weights and normalisation, the optimizer and scheduler,
the number of finished epochs, the training settings, the data's clip names and lengths and
every RNG state, so ``resume=True`` continues bit-for-bit where the checkpoint left off.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rfc_gym._atomic import atomic_path
from rfc_gym.kinematic.dataset import ClipSpec, WindowSampler, clip_state_sequences, split_heldout
from rfc_gym.kinematic.model import CVAE, MIN_STD, CVAEConfig

__all__ = [
    "CHECKPOINT_NAME",
    "CheckpointError",
    "TrainResult",
    "train_cvae",
    "load_cvae",
    "load_checkpoint",
    "resolve_checkpoint",
    "lr_factor",
    "COMPUTE_DTYPES",
    "resolve_compute_dtype",
]

#: File name of the checkpoint inside a training output directory.
CHECKPOINT_NAME = "cvae.pt"
#: Value of the checkpoint's ``format`` key; anything else is not ours.
CHECKPOINT_FORMAT = "rfc_gym.cvae"
#: Bumped whenever the checkpoint layout changes incompatibly.
CHECKPOINT_VERSION = 1
#: Seed of the private generator used for held-out evaluation, so evaluating never moves the
#: training RNG streams (and resumed runs stay identical to uninterrupted ones).
_EVAL_SEED = 12345
#: Held-out windows evaluated per evaluation (a fixed, evenly spaced subset).
_EVAL_MAX_WINDOWS = 2048
#: ``compute_dtype`` values (besides ``"auto"``): the dtype of the training step's matrix products.
COMPUTE_DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "bfloat16": torch.bfloat16}


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, not a CVAE checkpoint, or written by a
    run whose settings differ from the one trying to resume it."""


@dataclass
class TrainResult:
    """What :func:`train_cvae` returns. ``history`` has one dict per epoch run in this call
    (``epoch``, ``loss``, ``recon``, ``kl``, ``lr``, and ``heldout_recon`` when evaluated)."""

    model: CVAE
    checkpoint: Path
    epochs_done: int
    history: list[dict[str, float]] = field(default_factory=list)


def lr_factor(epoch: int, fixed_epochs: int, decay_epochs: int) -> float:
    """Multiplier of the base lr during 0-based ``epoch``: 1 for the first ``fixed_epochs``,
    then ``1 − (epoch − fixed_epochs) / decay_epochs`` (so the last decay epoch runs at
    ``1/decay_epochs`` and the lr is 0 after it)."""
    if epoch < fixed_epochs:
        return 1.0
    if decay_epochs <= 0:
        return 0.0
    return max(0.0, 1.0 - (epoch - fixed_epochs) / decay_epochs)


def resolve_compute_dtype(compute_dtype: str) -> str:
    """``"float32"`` or ``"bfloat16"``; ``"auto"`` is bfloat16 where oneDNN has native bfloat16
    kernels on this CPU (AVX512-BF16 / AMX), else float32."""
    if compute_dtype == "auto":
        try:
            native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):  # a build without oneDNN
            native = False
        return "bfloat16" if native else "float32"
    if compute_dtype not in COMPUTE_DTYPES:
        raise ValueError(f"compute_dtype must be 'auto' or one of {', '.join(COMPUTE_DTYPES)}, got {compute_dtype!r}")
    return compute_dtype


def resolve_checkpoint(path_or_dir: str | os.PathLike) -> Path:
    """A checkpoint file from a file path or a training output directory."""
    p = Path(path_or_dir)
    if p.is_dir():
        p = p / CHECKPOINT_NAME
    if not p.is_file():
        raise FileNotFoundError(
            f"no CVAE checkpoint at {p}; pass a training output directory (holding "
            f"{CHECKPOINT_NAME}) or the checkpoint file, e.g. from 'rfc-gym cvae train --out DIR'"
        )
    return p


def load_checkpoint(path_or_dir: str | os.PathLike) -> dict[str, Any]:
    """The checkpoint dict, checked to be a readable CVAE checkpoint of our format version."""
    path = resolve_checkpoint(path_or_dir)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, garbage bytes, foreign pickle...
        raise CheckpointError(
            f"cannot read CVAE checkpoint {path} ({type(exc).__name__}: {exc}); the file is "
            f"corrupt or not a checkpoint: delete it and train again (without resume)"
        ) from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} is not an rfc_gym CVAE checkpoint (no format={CHECKPOINT_FORMAT!r} key); "
            f"point at the cvae.pt written by 'rfc-gym cvae train'"
        )
    if ckpt.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {ckpt.get('format_version')}, this rfc_gym "
            f"reads version {CHECKPOINT_VERSION}; retrain with this version"
        )
    missing = {"config", "model", "epoch"} - set(ckpt)
    if missing:
        raise CheckpointError(f"{path} lacks {sorted(missing)}; it is incomplete: retrain")
    return ckpt


def _model_from_checkpoint(ckpt: dict[str, Any], path: str | os.PathLike) -> CVAE:
    try:
        config = CVAEConfig.from_dict(dict(ckpt["config"]))
        model = CVAE(config)
        model.load_state_dict(ckpt["model"])
    except (ValueError, TypeError, RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{path}: weights do not match the stored config ({exc}); retrain") from exc
    bad = [name for name, t in model.state_dict().items() if not torch.isfinite(t).all()]
    if bad:
        raise CheckpointError(
            f"{path}: {', '.join(bad[:3])}{' …' if len(bad) > 3 else ''} hold non-finite values (NaN or inf): the "
            "checkpoint is damaged or training diverged; retrain or use another checkpoint"
        )
    if not (model.std >= MIN_STD).all():
        raise CheckpointError(
            f"{path}: the normalisation std has entries below {MIN_STD:g} (the model divides by it); the checkpoint "
            "is damaged: retrain"
        )
    return model


def load_cvae(path_or_dir: str | os.PathLike) -> CVAE:
    """The trained model (CPU, eval mode) from a checkpoint file or its output directory."""
    ckpt = load_checkpoint(path_or_dir)
    model = _model_from_checkpoint(ckpt, path_or_dir)
    model.eval()
    return model


def _save(path: Path, payload: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def _evaluate(model: CVAE, sampler: WindowSampler | None, batch_size: int) -> float | None:
    """Mean held-out reconstruction term (posterior sample from a fixed private seed)."""
    if sampler is None:
        return None
    stride = max(1, sampler.num_windows // _EVAL_MAX_WINDOWS)
    past, fut = sampler.all_windows(stride)
    gen = torch.Generator().manual_seed(_EVAL_SEED)
    total, n = 0.0, 0
    was_training = model.training
    model.eval()
    with torch.no_grad():
        for i in range(0, len(past), batch_size):
            p = torch.from_numpy(past[i : i + batch_size])
            out = model.loss(p, torch.from_numpy(fut[i : i + batch_size]), generator=gen)
            total += float(out["recon"]) * len(p)
            n += len(p)
    model.train(was_training)
    return total / n


def train_cvae(
    clips: ClipSpec,
    out_dir: str | os.PathLike,
    epochs: int = 1000,
    windows_per_epoch: int = 10000,
    batch_size: int = 256,
    lr: float = 1e-3,
    lr_fixed_epochs: int = 200,
    lr_decay_epochs: int = 800,
    p: int = 10,
    f: int = 30,
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
    *,
    z_dim: int = 128,
    hidden_size: int = 128,
    mlp_sizes: tuple[int, ...] = (300, 200),
    beta: float = 10.0,
    kl_tolerance: float = 10.0,
    heldout_fraction: float = 0.1,
    checkpoint_every: int = 20,
    skeleton: str | None = None,
    data_dir: str | os.PathLike | None = None,
    compute_dtype: str = "auto",
    threads: int | None = None,
) -> TrainResult:
    """Train the CVAE on ``clips`` (registry names, default all 8, or name → (qpos, qvel)).

    :param epochs: total epochs to have finished when this returns (with ``resume=True``, the
        checkpoint's finished epochs count; ``epochs`` may exceed the original target).
    :param p: past frames; :param f: future frames (30 Hz).
    :param heldout_fraction: tail of each clip held out for the ``heldout/recon`` scalar
        (:func:`~rfc_gym.kinematic.dataset.split_heldout`); 0 trains on everything.
    :param resume: continue ``OUT/cvae.pt``. Without it an existing checkpoint is refused
        rather than silently overwritten.
    :param compute_dtype: ``"auto"``, ``"float32"`` or ``"bfloat16"`` (module docstring); the
        resolved value is a training setting, so a resumed run must use the same.
    :param threads: torch intra-op threads during training (None: leave torch's setting);
        restored on return.
    :raises CheckpointError: resuming a corrupt checkpoint or one with other settings.
    """
    from rfc_gym.cli.checks import validate_out_dir  # noqa: PLC0415 - the CLI's own check of a folder to write

    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be an integer ≥ 1 (total epochs to have finished), got {epochs!r}")
    out = validate_out_dir(out_dir, what="out_dir (--out)")
    ckpt_path = out / CHECKPOINT_NAME
    if resume and not ckpt_path.is_file():
        raise FileNotFoundError(f"cannot resume: no checkpoint {ckpt_path}; drop resume to start a new run")
    if not resume and ckpt_path.exists():
        raise FileExistsError(
            f"{ckpt_path} exists; pass resume=True (--resume) to continue it or choose another output directory"
        )
    if batch_size < 1 or windows_per_epoch < 1 or checkpoint_every < 1:
        raise ValueError("batch_size, windows_per_epoch and checkpoint_every must be ≥ 1")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be an integer ≥ 1 or None, got {threads!r}")
    compute_dtype = resolve_compute_dtype(compute_dtype)
    low_precision = compute_dtype != "float32"

    seqs = clip_state_sequences(clips, skeleton=skeleton, data_dir=data_dir)
    split = split_heldout(seqs, p + f, heldout_fraction)
    train_sampler = WindowSampler(split.train, p, f)
    held_sampler = WindowSampler(split.heldout, p, f) if split.heldout else None
    nq = seqs[0].nq
    nv = nq - 1  # free root: 7 qpos ↔ 6 qvel, hinges 1 ↔ 1
    data_info = {s.name: int(s.num_frames) for s in seqs}
    settings = {
        "windows_per_epoch": int(windows_per_epoch),
        "batch_size": int(batch_size),
        "lr": float(lr),
        "lr_fixed_epochs": int(lr_fixed_epochs),
        "lr_decay_epochs": int(lr_decay_epochs),
        "seed": int(seed),
        "heldout_fraction": float(heldout_fraction),
        "compute_dtype": compute_dtype,
    }
    frames = train_sampler.frames()
    config = CVAEConfig(
        state_dim=train_sampler.state_dim, past_frames=p, future_frames=f, z_dim=z_dim,
        hidden_size=hidden_size, mlp_sizes=tuple(mlp_sizes), beta=beta, kl_tolerance=kl_tolerance,
        nq=nq, nv=nv,
    )

    # Weight initialisation from ``seed`` without disturbing the caller's global torch RNG;
    # training itself draws only from ``rng`` (windows) and ``noise`` (reparameterisation).
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = CVAE(config, mean=frames.mean(axis=0), std=frames.std(axis=0))
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda e: lr_factor(e, lr_fixed_epochs, lr_decay_epochs)
    )
    rng = np.random.default_rng(seed)
    noise = torch.Generator().manual_seed(seed)
    start_epoch = 0

    if resume:
        ckpt = load_checkpoint(ckpt_path)
        diffs = []
        for key, mine in (("config", config.to_dict()), ("settings", settings), ("data", data_info)):
            theirs = ckpt.get(key, {})
            for k in sorted(set(mine) | set(theirs)):
                if mine.get(k) != theirs.get(k):
                    diffs.append(f"{key}.{k}: checkpoint {theirs.get(k)!r} vs now {mine.get(k)!r}")
        if diffs:
            raise CheckpointError(
                f"cannot resume {ckpt_path}: it was trained with other settings ("
                + "; ".join(diffs)
                + "); rerun with the checkpoint's settings or use a new output directory"
            )
        model = _model_from_checkpoint(ckpt, ckpt_path)
        optimizer = torch.optim.Adam(model.parameters(), lr=lr)
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda e: lr_factor(e, lr_fixed_epochs, lr_decay_epochs)
        )
        try:
            optimizer.load_state_dict(ckpt["optimizer"])
            scheduler.load_state_dict(ckpt["scheduler"])
            rng.bit_generator.state = ckpt["rng"]["numpy"]
            noise.set_state(ckpt["rng"]["noise"])
        except (KeyError, ValueError, TypeError, RuntimeError) as exc:
            raise CheckpointError(f"{ckpt_path}: optimizer/scheduler/RNG state unusable ({exc}); retrain") from exc
        start_epoch = int(ckpt["epoch"])

    def payload(epoch: int) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "config": config.to_dict(),
            "settings": settings,
            "data": data_info,
            "model": model.state_dict(),
            "normalization": {"mean": model.mean.clone(), "std": model.std.clone()},
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "epoch": epoch,
            "rng": {
                "numpy": rng.bit_generator.state,
                "noise": noise.get_state(),
            },
        }

    from torch.utils.tensorboard import SummaryWriter  # slow import: only when training
    from tqdm.auto import tqdm

    history: list[dict[str, float]] = []
    # purge_step drops events a crashed run logged after its last checkpoint.
    writer = SummaryWriter(log_dir=str(out / "tensorboard"), purge_step=start_epoch if resume else None)
    caller_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    model.train()
    try:
        bar = tqdm(range(start_epoch, epochs), initial=start_epoch, total=max(epochs, start_epoch),
                   disable=not progress, desc="cvae", unit="epoch")
        for epoch in bar:
            cur_lr = optimizer.param_groups[0]["lr"]
            past_np, fut_np = train_sampler.sample(windows_per_epoch, rng)
            sums = {"loss": 0.0, "recon": 0.0, "kl": 0.0}
            for i in range(0, windows_per_epoch, batch_size):
                past = torch.from_numpy(past_np[i : i + batch_size])
                fut = torch.from_numpy(fut_np[i : i + batch_size])
                with torch.autocast("cpu", dtype=COMPUTE_DTYPES[compute_dtype], enabled=low_precision):
                    terms = model.loss(past, fut, generator=noise)
                optimizer.zero_grad(set_to_none=True)
                terms["loss"].backward()
                optimizer.step()
                for k in sums:
                    sums[k] += float(terms[k].detach()) * len(past)
            scheduler.step()
            row = {"epoch": epoch + 1, "lr": cur_lr, **{k: v / windows_per_epoch for k, v in sums.items()}}
            done = epoch + 1
            if done % checkpoint_every == 0 or done == epochs:
                held = _evaluate(model, held_sampler, batch_size)
                if held is not None:
                    row["heldout_recon"] = held
                    writer.add_scalar("heldout/recon", held, done)
                _save(ckpt_path, payload(done))
            for k in ("loss", "recon", "kl", "lr"):
                writer.add_scalar(f"train/{k}", row[k], done)
            history.append(row)
            bar.set_postfix(loss=f"{row['loss']:.3g}", recon=f"{row['recon']:.3g}", kl=f"{row['kl']:.3g}")
    finally:
        writer.close()
        torch.set_num_threads(caller_threads)
    if not ckpt_path.exists():  # e.g. resume with epochs already reached and nothing saved yet
        _save(ckpt_path, payload(start_epoch))
    model.eval()
    return TrainResult(model=model, checkpoint=ckpt_path, epochs_done=max(epochs, start_epoch), history=history)
