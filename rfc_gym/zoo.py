"""Run an RL Zoo script with the RFC env ids registered: ``python -m rfc_gym.zoo SCRIPT ARGS...``.

``rl_zoo3.train`` and ``rl_zoo3.enjoy`` take ``--gym-packages rfc_gym``; ``rl_zoo3.record_video``
(and ``record_training``) have no such flag, and Gymnasium 1.x discovers no env packages by
itself. This runs ``rl_zoo3.SCRIPT`` as ``__main__`` after ``import rfc_gym``::

    MUJOCO_GL=egl python -m rfc_gym.zoo record_video --algo ppo --env RFCHumanoid-Implicit-v0 \\
        -f logs/ -n 300 -o videos/

SCRIPT is one of :data:`SCRIPTS`; ARGS are the script's own.
"""

from __future__ import annotations

import runpy
import sys

import rfc_gym  # noqa: F401 - registers the env ids

__all__ = ["SCRIPTS", "main"]

SCRIPTS = ("train", "enjoy", "record_video", "record_training")


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SCRIPTS:
        raise SystemExit(f"usage: python -m rfc_gym.zoo {{{','.join(SCRIPTS)}}} [ARGS...]  (RL Zoo's own arguments)")
    script, rest = argv[0], argv[1:]
    sys.argv = [f"rl_zoo3.{script}", *rest]
    runpy.run_module(f"rl_zoo3.{script}", run_name="__main__", alter_sys=True)


if __name__ == "__main__":  # pragma: no cover
    main()
