"""Checks of command-line arguments that several ``rfc-gym`` commands share, run when the
arguments are parsed, so that a bad ``--out`` or env kwarg fails at once with a message (exit
status 2) rather than as a traceback after minutes of work.

* :func:`validate_out_path` / :func:`out_file`: a file the command will write (``view --out``,
  ``data view --out``, ``model export --out``): not empty, not an existing directory, no file
  where a parent folder must be, the parent writable.
* :func:`validate_out_dir` / :func:`out_dir`: a folder the command will write into (``train --out``).
* :func:`check_env_kwargs`: env constructor kwargs against the env id's signature, with the nearest
  valid names for a misspelt one (difflib).
"""

from __future__ import annotations

import argparse
import inspect
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

__all__ = ["validate_out_path", "validate_out_dir", "out_file", "out_dir", "env_kwarg_names", "check_env_kwargs"]


def _first_existing_ancestor(path: Path) -> Path:
    for parent in path.parents:
        if parent.exists():
            return parent
    return Path(".")


def _label(what: str, text: str) -> str:
    """How a message names the argument: "--out x.rrd", or just "x.rrd" (argparse adds the flag)."""
    return f"{what} {text}" if what else text


def _check_parents(path: Path, text: str, what: str) -> None:
    """No file where a folder of ``path`` must be, and the nearest existing folder writable."""
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{_label(what, text)}: {parent} is a file, so nothing can be written under it; choose another path")
    base = _first_existing_ancestor(path)
    if not os.access(base, os.W_OK | os.X_OK):
        raise ValueError(f"{_label(what, text)}: the folder {base} is not writable; choose another path")


def validate_out_path(path: str | os.PathLike, suffix: str | None = None, what: str = "--out") -> Path:
    """``path`` as a file to write: refused when empty, an existing directory, under a file, in a
    folder that is not writable, or (with ``suffix``, e.g. ``".rrd"``) without that suffix.

    :returns: the path, ``~`` expanded.
    :raises ValueError: naming ``what``, the path and the fix.
    """
    text = os.fspath(path)
    if not text.strip():
        raise ValueError(f"{what + ': ' if what else ''}empty path; give the file to write{f', e.g. out{suffix}' if suffix else ''}")
    p = Path(text).expanduser()
    if p.is_dir() or text.endswith(("/", os.sep)):
        example = f", e.g. {p / ('out' + suffix)}" if suffix else ""
        raise ValueError(f"{_label(what, text)} is a folder; give a file name inside it{example}")
    if suffix is not None and p.suffix.lower() != suffix.lower():
        raise ValueError(f"{_label(what, text)}: the file must end in {suffix}: name it e.g. {p.with_suffix(suffix).name}")
    _check_parents(p, text, what)
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{_label(what, text)} exists and is not writable; choose another path")
    return p


def validate_out_dir(path: str | os.PathLike, what: str = "--out") -> Path:
    """``path`` as a folder to write into: refused when empty, an existing file, under a file,
    or not writable. It need not exist yet."""
    text = os.fspath(path)
    if not text.strip():
        raise ValueError(f"{what + ': ' if what else ''}empty path; give the run folder, e.g. runs/cartwheel")
    p = Path(text).expanduser()
    if p.exists() and not p.is_dir():
        raise ValueError(f"{_label(what, text)} is a file; it must be a folder (the run folder is created if missing)")
    _check_parents(p, text, what)
    if p.is_dir() and not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{_label(what, text)} is not writable; choose another folder")
    return p


def _argparse_type(check: Callable[[str], Path], name: str) -> Callable[[str], Path]:
    def parse(text: str) -> Path:
        try:
            return check(text)
        except ValueError as exc:
            # argparse reports it as "argument --out: <message>" and exits with status 2.
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = name  # argparse names the type in some messages
    return parse


def out_file(suffix: str | None = None) -> Callable[[str], Path]:
    """An argparse ``type=`` for a file to write (:func:`validate_out_path`)."""
    return _argparse_type(lambda t: validate_out_path(t, suffix, what=""), "output file")


def out_dir() -> Callable[[str], Path]:
    """An argparse ``type=`` for a folder to write into (:func:`validate_out_dir`)."""
    return _argparse_type(lambda t: validate_out_dir(t, what=""), "output folder")


def _parameters(fn: Any) -> tuple[set[str], bool]:
    sig = inspect.signature(fn)
    names = {n for n, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    has_var_kw = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())
    return names - {"self"}, has_var_kw


def env_kwarg_names(env_id: str) -> set[str]:
    """The kwargs ``gym.make(env_id, ...)`` accepts: its entry point's parameters, plus the RFC
    env's when the entry point forwards ``**kwargs`` to it (the synthesis ids)."""
    import gymnasium as gym

    import rfc_gym  # noqa: F401 - registers the ids
    from rfc_gym.envs.humanoid_env import RFCHumanoidEnv

    entry = gym.spec(env_id).entry_point
    creator = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    names, var_kw = _parameters(creator.__init__ if isinstance(creator, type) else creator)
    if var_kw:
        names |= _parameters(RFCHumanoidEnv.__init__)[0]
    return names - {"render_mode"}


def check_env_kwargs(env_id: str, kwargs: Iterable[str], flag: str = "--env-kwarg") -> None:
    """Refuse kwarg names ``env_id`` does not take, suggesting the nearest valid ones.

    :raises ValueError: e.g. ``--env-kwarg init_nosie: RFCHumanoid-Implicit-v0 has no such
        argument; did you mean init_noise? Valid: ...``.
    """
    from rfc_gym.envs.humanoid_env import nearest_names  # noqa: PLC0415 - MuJoCo only when checking

    valid = env_kwarg_names(env_id)
    for name in kwargs:
        if name not in valid:
            close = nearest_names(name, valid)
            hint = f"; did you mean {' or '.join(close)}?" if close else "."
            raise ValueError(
                f"{flag} {name}: {env_id} has no such argument{hint} Valid names: {', '.join(sorted(valid))}"
                " (see rfc_gym/envs/humanoid_env.py)."
            )
