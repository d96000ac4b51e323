"""``rfc-gym view`` and ``rfc-gym data view``: rerun recordings (and mp4 videos) of policies and clips.

* ``rfc-gym view MODEL_OR_RUN --out run.rrd [--clip NAME] [--episodes N] [--start-frame K|random]
  [--video out.mp4] [--spawn] [--env ID] [--every N] [--max-steps N] [--body-frames] [--seed S]``:
  roll a trained policy out (deterministic actions, its VecNormalize statistics) and record every
  episode with :class:`~rfc_gym.wrappers.rerun_recorder.RerunRecorder`: humanoid, reference ghost,
  residual force / torque arrows, contacts, rewards, joint torques.
* ``rfc-gym data view NAME --out clip.rrd [--video clip.mp4] [--start-frame K] [--max-frames N]``:
  the kinematic reference of a clip alone, one recorded state per 30 Hz frame.

``MODEL_OR_RUN`` is whatever :func:`rfc_gym.sb3.evaluate.load_policy` accepts: an ``rfc-gym train``
run folder, an RL Zoo run folder, or a model ``.zip`` (with ``--env`` when its name is not an env
id). Recordings and videos are written atomically (complete, or not at all). ``--spawn`` also
streams to a live rerun viewer, only where a display exists. ``--video`` needs an OpenGL backend
and imageio-ffmpeg: see :mod:`rfc_gym.viz.video`.

The recording helpers (and :func:`write_samples_rrd`, the ``.rrd`` writer of ``rfc-gym cvae
sample``) live in :mod:`rfc_gym.viz.recording`; they are re-exported here.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rfc_gym.cli.checks import out_file
from rfc_gym.viz.recording import log_poses, open_stream, reference_model, write_samples_rrd

__all__ = [
    "register", "add_data_view", "cmd_view", "cmd_data_view", "ViewResult", "view_policy",
    "view_reference", "write_samples_rrd", "spawn_possible", "reference_model",
]

_NO_DISPLAY = (
    "--spawn: no display here (DISPLAY and WAYLAND_DISPLAY are unset), so no viewer is opened; the "
    "recording is still written to {out}. Open it on a machine with a display: rerun {out}"
)


# ------------------------------------------------------------------------------- parsers


def _start_frame(text: str) -> int | str:
    if text == "random":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frame index or 'random', got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"frame index must be >= 0, got {value}")
    return value


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def _add_video_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--video", default=None, metavar="OUT.mp4",
                   help="also render an mp4 (MuJoCo offscreen; headless: MUJOCO_GL=egl or osmesa)")
    p.add_argument("--video-size", default="640x480", metavar="WxH",
                   help="video frame size in pixels, multiples of 16 (default 640x480)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the top-level ``view`` command to the ``rfc-gym`` parser."""
    p = subparsers.add_parser(
        "view",
        help="record a trained policy's rollouts to a rerun .rrd (and an mp4)",
        description="Roll a trained policy out with deterministic actions and record each episode "
        "to a rerun .rrd: humanoid, reference ghost, residual force/torque arrows, contacts, "
        "rewards, joint torques. Open it with `rerun OUT.rrd`.",
    )
    p.add_argument("model", metavar="MODEL_OR_RUN",
                   help="rfc-gym train run folder, shipped model (models/NAME), RL Zoo run folder, or model .zip")
    p.add_argument("--out", required=True, type=out_file(".rrd"), metavar="OUT.rrd", help="recording to write")
    p.add_argument("--clip", default=None, help="clip to track (default: the run's training clip)")
    p.add_argument("--env", default=None, metavar="ID",
                   help="env id, when a model .zip's name does not tell it")
    p.add_argument("--vec-normalize", default=None, metavar="PKL",
                   help="VecNormalize statistics of a bare model .zip (default: found next to it; checked)")
    p.add_argument("--no-normalize", action="store_true",
                   help="raw observations: the policy was trained without VecNormalize")
    p.add_argument("--episodes", type=_positive, default=1, help="episodes to record (default 1)")
    p.add_argument("--start-frame", type=_start_frame, default=0, metavar="K|random",
                   help="reference frame each episode starts from (default 0)")
    p.add_argument("--max-steps", type=_positive, default=None,
                   help="cap on each episode's policy steps (default: the clip's end)")
    p.add_argument("--every", type=_positive, default=1, help="record every N-th step (default 1)")
    p.add_argument("--body-frames", action="store_true",
                   help="also record each body's frame (one transform per body per step; slower)")
    p.add_argument("--seed", type=int, default=0, help="reset seed of episode 0 (episode k: seed + k)")
    p.add_argument("--spawn", action="store_true", help="also stream to a live rerun viewer (needs a display)")
    _add_video_args(p)
    p.set_defaults(func=cmd_view)


def add_data_view(data_subparsers: argparse._SubParsersAction) -> None:
    """Add ``view`` to the ``rfc-gym data`` subcommands (called by :mod:`rfc_gym.cli.data_cmd`)."""
    p = data_subparsers.add_parser(
        "view",
        help="record a clip's kinematic reference to a rerun .rrd (and an mp4)",
        description="Record the reference motion of a clip alone (no physics), one state per "
        "30 Hz frame on the `step` timeline (= the frame index). Open it with `rerun OUT.rrd`.",
    )
    p.add_argument("name", metavar="NAME", help="clip name, CMU id such as 90_02, or an .amc path")
    p.add_argument("--out", required=True, type=out_file(".rrd"), metavar="OUT.rrd", help="recording to write")
    p.add_argument("--skeleton", default=None, metavar="SS", help="CMU skeleton subject or .asf path")
    p.add_argument("--data-dir", default=None, help="extra data root searched first")
    p.add_argument("--start-frame", type=_start_frame, default=0, metavar="K", help="first frame (default 0)")
    p.add_argument("--max-frames", type=_positive, default=None, help="record at most N frames")
    p.add_argument("--spawn", action="store_true", help="also stream to a live rerun viewer (needs a display)")
    _add_video_args(p)
    p.set_defaults(func=cmd_data_view)


def _video_size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = (0, 0)
    if not sep or min(size) < 1:
        raise ValueError(f"--video-size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 640x480")
    return size


def check_suffix(path: str | Path | None, suffix: str, flag: str) -> None:
    """Refuse ``path`` unless it ends in ``suffix`` (what the writer produces), naming the fix."""
    if path is not None and Path(path).suffix.lower() != suffix:
        raise ValueError(f"{flag} {path}: the file written is a {suffix} file; name it e.g. {Path(path).with_suffix(suffix)}")


def _run(func: Any, args: argparse.Namespace) -> int:
    from rfc_gym.viz.video import VideoError, mujoco_gl_problem

    check_suffix(args.out, ".rrd", "--out")
    check_suffix(getattr(args, "video", None), ".mp4", "--video")

    problem = mujoco_gl_problem()
    if problem is not None:
        print(f"rfc-gym: error: {problem}", file=sys.stderr)
        return 2
    try:
        return int(func(args))
    except VideoError as exc:
        print(f"rfc-gym: error: {exc}", file=sys.stderr)
        return 2


# ------------------------------------------------------------------------------- helpers


def spawn_possible(spawn: bool, out: str | Path) -> bool:
    """``spawn`` where a display exists; otherwise say so on stderr and return False."""
    from rfc_gym.viz.video import has_display

    if spawn and not has_display():
        print(_NO_DISPLAY.format(out=out), file=sys.stderr)
        return False
    return spawn


# ------------------------------------------------------------------------------- data view


def view_reference(
    clip: str,
    out: str | Path,
    skeleton: str | None = None,
    data_dir: str | None = None,
    start_frame: int = 0,
    max_frames: int | None = None,
    video: str | Path | None = None,
    video_size: tuple[int, int] = (640, 480),
    spawn: bool = False,
) -> int:
    """Record frames ``start_frame…`` of ``clip``'s reference under ``world/ref``; returns the count.

    Step ``k`` of the recording is clip frame ``k`` (30 Hz), ``sim_time = k / fps`` seconds; the
    reference is drawn in the reference blue (:data:`rfc_gym.mocap.scene.REF_SOLID_RGBA`), with the floor.
    """
    from rfc_gym._atomic import atomic_path
    from rfc_gym.mocap.reference import load_reference
    from rfc_gym.viz import rerun_log as rl

    ref = load_reference(clip, skeleton=skeleton, data_dir=data_dir)
    if not 0 <= int(start_frame) < ref.num_frames:
        raise ValueError(f"--start-frame {start_frame}: clip {ref.clip_name!r} has frames 0..{ref.num_frames - 1}")
    end = ref.num_frames if max_frames is None else min(ref.num_frames, int(start_frame) + int(max_frames))
    frames = range(int(start_frame), end)
    model = reference_model(ref)
    qpos = ref.qpos[frames.start:frames.stop]
    if video is not None:  # first, so a missing OpenGL backend fails before anything is written
        from rfc_gym.viz.video import write_reference_video

        write_reference_video(model, qpos, video, fps=ref.fps, width=video_size[0], height=video_size[1],
                              clip=ref.clip_name, first_frame=frames.start)
    out = Path(out)
    with atomic_path(out, suffix=".rrd") as tmp:
        rec = open_stream(tmp, f"{ref.clip_name} reference", spawn)
        try:
            # The reference in the scheme's reference blue, as everywhere (rfc_gym.mocap.scene).
            log_poses(rec, model, rl.REF_ROOT, qpos, frames, ref.fps, rgba=rl.REF_SOLID_RGBA)
            rec.flush()
        finally:
            rec.disconnect()
    return len(frames)


def cmd_data_view(args: argparse.Namespace) -> int:
    def run(a: argparse.Namespace) -> int:
        if a.start_frame == "random":
            raise ValueError("--start-frame for `data view` is a frame index")
        n = view_reference(
            a.name, a.out, skeleton=a.skeleton, data_dir=a.data_dir, start_frame=a.start_frame,
            max_frames=a.max_frames, video=a.video, video_size=_video_size(a.video_size),
            spawn=spawn_possible(a.spawn, a.out),
        )
        print(f"wrote {n} frames of {a.name} to {a.out}" + (f" and {a.video}" if a.video else ""))
        return 0

    return _run(run, args)


# ------------------------------------------------------------------------------- view (policy)


@dataclass
class ViewResult:
    """What :func:`view_policy` recorded: per episode its length (steps), return, start frame."""

    out: Path
    video: Path | None
    env_id: str
    clip: str
    episodes: list[dict[str, Any]] = field(default_factory=list)
    video_frames: int = 0


def view_policy(
    model_or_run: str | Path,
    out: str | Path,
    clip: str | None = None,
    episodes: int = 1,
    start_frame: int | str = 0,
    env_id: str | None = None,
    vec_normalize: str | Path | None = None,
    max_steps: int | None = None,
    normalize: bool = True,
    every: int = 1,
    body_frames: bool = False,
    seed: int = 0,
    video: str | Path | None = None,
    video_size: tuple[int, int] = (640, 480),
    spawn: bool = False,
) -> ViewResult:
    """Roll ``episodes`` deterministic episodes of a trained policy out and record them.

    The policy, its VecNormalize statistics and its training env settings come from
    :func:`rfc_gym.sb3.evaluate.load_policy`; episodes run through
    :func:`rfc_gym.sb3.evaluate.rollout_episode` (episode k reset with ``seed + k``).
    """
    import gymnasium as gym

    import rfc_gym.envs  # noqa: F401 - registers the env ids
    from rfc_gym._atomic import atomic_path
    from rfc_gym.sb3.evaluate import load_policy, rollout_episode
    from rfc_gym.wrappers.rerun_recorder import RerunRecorder

    from rfc_gym.models import resolve

    policy = load_policy(resolve(model_or_run), env_id=env_id, vec_normalize=vec_normalize, normalize=normalize)
    clip = clip or policy.clip
    if clip is None:
        raise ValueError(f"{model_or_run} does not record its training clip; pass --clip NAME")
    env = gym.make(policy.env_id, **{**policy.env_kwargs, "clip": clip})
    base = env.unwrapped
    if getattr(base, "residual_mode", "none") != "none":
        # As in training: r = r_im + w_reg r_reg, and info["reward_residual"] → scalars/reward/residual.
        from rfc_gym.wrappers.residual_regularizer import ResidualRegularizer

        env = ResidualRegularizer(env)
    want = policy.model.observation_space.shape
    if env.observation_space.shape != want:
        env.close()
        raise ValueError(
            f"{policy.source} expects observations of shape {want}, but {policy.env_id} on clip {clip!r} "
            f"gives {env.observation_space.shape}; view it with the env settings it was trained with"
        )
    if start_frame != "random" and not 0 <= int(start_frame) <= base.reference.num_frames - 2:
        env.close()
        raise ValueError(
            f"--start-frame {start_frame}: clip {clip!r} has {base.reference.num_frames} frames; "
            f"use 0..{base.reference.num_frames - 2} or 'random'"
        )
    result = ViewResult(Path(out), Path(video) if video is not None else None, policy.env_id, clip)
    video_env = None
    try:
        if video is not None:  # first, so a missing OpenGL backend fails before the rollout
            from rfc_gym.viz.video import VideoRecorder

            video_env = VideoRecorder(env, video, width=video_size[0], height=video_size[1])
        with atomic_path(result.out, suffix=".rrd") as tmp:
            recorder = RerunRecorder(
                video_env if video_env is not None else env, tmp,
                recording_name=f"{policy.env_id} {clip}", every=every,
                log_body_transforms=body_frames, spawn=spawn,
            )
            try:
                for k in range(int(episodes)):
                    record = rollout_episode(recorder, policy.act, start_frame, seed=seed + k, max_steps=max_steps)
                    result.episodes.append({
                        "start_frame": record.start_frame, "steps": len(record.rewards),
                        "return": float(record.rewards.sum()), "completed": record.completed,
                        "terminated": record.terminated,
                    })
            finally:
                recorder.close_recording()
        if video_env is not None:
            result.video_frames = video_env.frames
            video_env.finish()
            video_env = None
    finally:
        if video_env is not None:
            video_env.finish(ok=False)
        env.close()
    return result


def cmd_view(args: argparse.Namespace) -> int:
    def run(a: argparse.Namespace) -> int:
        result = view_policy(
            a.model, a.out, clip=a.clip, episodes=a.episodes, start_frame=a.start_frame,
            env_id=a.env, vec_normalize=a.vec_normalize, max_steps=a.max_steps, every=a.every,
            normalize=not a.no_normalize,
            body_frames=a.body_frames, seed=a.seed, video=a.video,
            video_size=_video_size(a.video_size), spawn=spawn_possible(a.spawn, a.out),
        )
        for k, ep in enumerate(result.episodes):
            end = "completed" if ep["completed"] else ("fell" if ep["terminated"] else "cut")
            print(f"episode {k}: from frame {ep['start_frame']}, {ep['steps']} steps, "
                  f"return {ep['return']:.2f} ({end})")
        print(f"wrote {result.out}" + (f" and {result.video} ({result.video_frames} frames)" if result.video else ""))
        return 0

    return _run(run, args)
