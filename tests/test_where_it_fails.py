"""``benchmarks/where_it_fails.py``: the heading error and the heading-aligned positions against
rotation matrices written out by hand, and the root-relative error they give."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_where_it_fails", REPO / "benchmarks" / "where_it_fails.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(spec.name, None)


def _about_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_about_z(deg: float) -> np.ndarray:
    return np.array([np.cos(np.radians(deg) / 2), 0.0, 0.0, np.sin(np.radians(deg) / 2)])


def test_a_pose_turned_about_its_root_is_all_heading_error(bench):
    from rfc_gym.metrics import root_relative_mpjpe

    rng = np.random.default_rng(0)
    ref = rng.normal(size=(3, 5, 3))
    turns = np.array([0.0, 30.0, 170.0])
    sim = np.stack([ref[t, :1] + (ref[t] - ref[t, :1]) @ _about_z(d).T for t, d in enumerate(turns)])
    ref_quat = np.tile(_quat_about_z(-100.0), (3, 1))  # both headings near the ±180° wrap
    sim_quat = np.stack([_quat_about_z(-100.0 + d) for d in turns])

    yaw = bench.heading_error_deg(sim_quat, ref_quat)
    np.testing.assert_allclose(yaw, [0.0, 30.0, 170.0], atol=1e-9)
    aligned = bench.heading_aligned(sim, yaw)
    np.testing.assert_allclose(aligned, ref, atol=1e-9)
    assert root_relative_mpjpe(aligned, ref) < 1e-6
    # Without the alignment the error is the turned bodies' chord lengths: 2 r sin(θ / 2) per body,
    # r its horizontal distance from the root (a turn about z leaves the height as it is).
    radius = np.linalg.norm((ref - ref[:, :1])[..., :2], axis=-1)
    chords = 2 * radius * np.sin(np.radians(turns)[:, None] / 2)
    assert root_relative_mpjpe(sim, ref) == pytest.approx(chords.mean() * 1000, rel=1e-9)
