"""Clips a body can do. Capture rates (free fall at g), the original segments, feet that
stand, references without spikes, and a residual range that can hold the body up.

Everything is measured with MuJoCo's own functions on the reference's qpos (COM from body masses
and ``xipos``, floor distances from ``mj_geomDistance``), not with the package's arithmetic.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import rfc_gym  # noqa: F401  (registers the ids)
from rfc_gym.config import HumanoidConfig
from rfc_gym.mocap.reference import load_reference

pytestmark = pytest.mark.usefixtures("cmu_env")

G = 9.81
HOLD_STEPS = 300  # 10 s at 30 Hz


def _com_and_air(model: mujoco.MjModel, qpos: np.ndarray, clearance: float = 0.05):
    """Whole-body COM height (T,) and whether every geom is ``clearance`` above the ground (T,)."""
    d = mujoco.MjData(model)
    ground = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    body = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
    mass = model.body_mass
    com, air = np.empty(len(qpos)), np.empty(len(qpos), dtype=bool)
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_forward(model, d)
        com[t] = (mass * d.xipos[:, 2]).sum() / mass.sum()
        air[t] = min(mujoco.mj_geomDistance(model, d, ground, g, 1.0, None) for g in body) > clearance
    return com, air


def _longest_flight_acceleration(model, ref) -> float | None:
    """Vertical COM acceleration (m/s²) of a parabola fitted over ±3 frames around the COM apex of
    the longest airborne run (None: no run of 5 frames)."""
    com, air = _com_and_air(model, ref.qpos)
    runs, t = [], 0
    while t < len(air):
        if air[t]:
            e = t
            while e + 1 < len(air) and air[e + 1]:
                e += 1
            runs.append((t, e))
            t = e + 1
        else:
            t += 1
    runs = [r for r in runs if r[1] - r[0] + 1 >= 5]
    if not runs:
        return None
    a, b = max(runs, key=lambda r: r[1] - r[0])
    apex = a + int(np.argmax(com[a : b + 1]))
    lo, hi = max(a, apex - 3), min(b, apex + 3)
    t = np.arange(lo, hi + 1) / 30.0
    return float(2.0 * np.polyfit(t, com[lo : hi + 1], 2)[0])


@pytest.fixture(scope="module")
def model(references):
    return _model_of(references["cartwheel"])


def _model_of(ref):
    env = gym.make("RFCHumanoid-NoResidual-v0", reference=ref).unwrapped
    return env.model


# The clips with a flight phase (the others never leave the floor by 5 cm for 5 frames).
FLYING = ("backflip", "jump_kick", "side_flip", "handspring", "ballet1")


@pytest.mark.parametrize("clip", FLYING)
def test_flight_phases_fall_at_g(clip, references, model):
    acc = _longest_flight_acceleration(model, references[clip])
    assert acc is not None, f"{clip}: no flight phase"
    assert -1.25 * G <= acc <= -0.75 * G, f"{clip}: COM falls at {acc:.1f} m/s² in flight"


@pytest.mark.parametrize("cmu_id", ["88_01", "90_08", "90_11"])
def test_a_wrong_capture_rate_is_caught(cmu_id, model):
    """The same check on a 60 fps capture read at 120 fps: twice the speed, ~4 g (so the test
    above cannot pass by accident)."""
    acc = _longest_flight_acceleration(model, load_reference(cmu_id, capture_fps=120))
    assert acc is not None and acc < -2.0 * G, (cmu_id, acc)


def _hold(clip_or_ref, frame: int, config: HumanoidConfig | None = None) -> tuple[float, int | None]:
    """Hold a reference frame: PD targets = that pose, zero velocity, zero residual. Returns the
    largest |Δ root height| (m) over HOLD_STEPS steps and the first step it exceeded 5 cm. The
    servos damp at the paper's kd = 0.2 kp (the config's kd_ratio unless one is given)."""
    kw = {"config": config} if config is not None else {"kd_ratio": 0.2}
    env = gym.make("RFCHumanoid-Implicit-v0", clip=clip_or_ref, target_mode="reference", **kw).unwrapped
    q0 = env.reference.qpos[frame].copy()
    env.reset(seed=0)
    env.sim.set_state(q0, np.zeros(env.model.nv))
    zero = np.zeros(env.action_space.shape)
    worst, fell = 0.0, None
    for step in range(HOLD_STEPS):
        env.sim.apply_action(zero, q0[7:])  # target = the held pose
        assert env.sim.simulate()
        dz = abs(env.data.qpos[2] - q0[2])
        worst = max(worst, dz)
        if dz > 0.05 and fell is None:
            fell = step
    return worst, fell


@pytest.mark.parametrize("clip, frame", [("cartwheel", 0), ("90_05", 0)])
def test_standing_frames_can_be_held(clip, frame):
    """Where the performer stands still (COM speed under 0.1 m/s: the cartwheel segment's first
    frame, frame 0 of the whole 90_05 file), the retargeted pose stands for 10 s."""
    ref = load_reference(clip)
    com = ref.com
    speed = np.linalg.norm(com[frame + 1] - com[frame]) * ref.fps
    assert speed < 0.1, f"{clip} frame {frame} is not still ({speed:.3f} m/s)"
    worst, fell = _hold(clip, frame)
    assert fell is None and worst < 0.05, f"{clip} frame {frame}: root moved {worst:.3f} m (first >5 cm at step {fell})"


def test_the_old_feet_and_reference_cannot_stand():
    """The counterpart: capsule feet without a sole, the shank reaching below them, the clip only
    shifted vertically (no retargeting) — the humanoid falls within seconds."""
    from rfc_gym.config import DEFAULT_HUMANOID

    old = HumanoidConfig(foot=None, passive_radius={**DEFAULT_HUMANOID.passive_radius, "ltoes": 0.03, "rtoes": 0.03},
                         kd_ratio=0.2)
    worst, fell = _hold("cartwheel", 0, config=old)
    assert fell is not None and fell < 100, (worst, fell)


def test_the_cartwheel_spike_is_repaired(acclaim):
    """Raw 90_02 jumps the left femur by ~70° within two AMC frames around frame 398 and back;
    the reference of the segment moves no hinge faster than 25 rad/s."""
    text = acclaim.amc_path("90_02").read_text().splitlines()
    femur = [list(map(float, line.split()[1:])) for line in text if line.startswith("lfemur ")]
    jump = max(abs(femur[k + 2][0] - femur[k][0]) for k in range(394, 402))
    assert jump > 60.0, jump  # the glitch is in the data
    ref = load_reference("cartwheel")
    assert np.abs(ref.qvel[:, 6:]).max() < 25.0
    assert any(s["bone"] == "lfemur" and 396 <= s["first"] <= 400 for s in ref.report["spikes"]["spikes"])


def _rot_zyx(rx: float, rz: float) -> np.ndarray:
    """Rz(rz)·Rx(rx) (degrees), written out independently of the code under test."""
    a, c = math.radians(rz), math.radians(rx)
    rz_m = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    rx_m = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(c), -math.sin(c)], [0.0, math.sin(c), math.cos(c)]])
    return rz_m @ rx_m


def test_the_backflip_foot_flip_is_repaired(acclaim):
    """Raw 88_01 turns the left foot by ~176° between AMC frames 75 and 76 (1-based 76 → 77) and
    keeps it turned to the end; the reference moves no hinge faster than 40 rad/s (it was 81 with
    the foot clipped at its limits), and the report names the flip."""
    text = acclaim.amc_path("88_01").read_text().splitlines()
    foot = [list(map(float, line.split()[1:])) for line in text if line.startswith("lfoot ")]
    r0, r1 = _rot_zyx(*foot[74]), _rot_zyx(*foot[75])
    jump = math.degrees(math.acos(np.clip((np.trace(r0.T @ r1) - 1.0) / 2.0, -1.0, 1.0)))
    assert jump > 170.0, jump  # the flip is in the data, and it stays:
    assert all(abs(v[0]) > 150.0 for v in foot[76:]), "the raw left foot stays turned to the end"
    ref = load_reference("backflip")
    assert np.abs(ref.qvel[:, 6:]).max() < 40.0
    flips = ref.report["spikes"]["flips"]
    assert any(f["bone"] == "lfoot" and f["first"] == 75 and f["last"] == len(foot) - 1 for f in flips), flips


def test_flip_repair_on_synthetic_angles():
    """A 2-dof bone (rx, rz) whose solve jumps to the (rx + 180°, rz + 180°) branch (a different
    rotation: a half turn about y in between) and stays there: the smooth angles come back. A
    jump there and back (which side is the glitch?) and a fast but possible turn (40° per frame)
    are left alone."""
    from rfc_gym.mocap.spikes import find_flips

    t = np.arange(200)
    smooth = np.stack([20.0 * np.sin(t / 15.0), 10.0 * np.cos(t / 20.0)], axis=1)
    flipped = smooth.copy()
    flipped[80:] += [180.0, 180.0]
    fixed, runs = find_flips(flipped, ("rx", "rz"))
    assert runs == [(80, 199)]
    np.testing.assert_allclose((fixed - smooth + 180.0) % 360.0 - 180.0, 0.0, atol=1e-9)
    there_and_back = smooth.copy()
    there_and_back[80:150] += [180.0, 180.0]
    same, runs = find_flips(there_and_back, ("rx", "rz"))
    assert runs == [] and np.array_equal(same, there_and_back)
    turn = np.stack([np.minimum(t, 5) * 40.0 - 100.0, np.zeros_like(t, dtype=float)], axis=1)
    same, runs = find_flips(turn, ("rx", "rz"))
    assert runs == [] and np.array_equal(same, turn)


def test_standing_soles_are_on_the_floor(references, model):
    """Cartwheel frames where a foot stands (sole within 5 cm of the floor, within 20° of level,
    the foot moving under 0.2 m/s): the sole is within 1 cm of the floor (MuJoCo's geom distance)."""
    ref = references["cartwheel"]
    d = mujoco.MjData(model)
    ground = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    checked = 0
    for s in "lr":
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{s}foot_sole")
        foot = ref.body_names.index(f"{s}foot")
        speed = np.linalg.norm(np.gradient(ref.body_pos[:, foot], axis=0), axis=1) * ref.fps
        for t in range(ref.num_frames):
            d.qpos[:] = ref.qpos[t]
            mujoco.mj_kinematics(model, d)
            dist = mujoco.mj_geomDistance(model, d, ground, g, 1.0, None)
            tilt = math.degrees(math.acos(min(1.0, d.geom_xmat[g, 8])))
            if dist < 0.05 and tilt < 20.0 and speed[t] < 0.2:
                checked += 1
                assert -0.01 <= dist <= 0.01, f"{s}foot frame {t}: sole {dist:.3f} m from the floor"
    assert checked > 40  # the cartwheel stands on its feet at its start and end


def _root_steering(env, kp=2000.0, kd=200.0, kp_rot=300.0, kd_rot=40.0) -> tuple[int, bool, int]:
    """Joints on the reference (zero joint action), a root PD wrench (+ weight compensation) in
    the implicit residual, heading frame; returns (steps, truncated, clipped steps)."""
    ref, d = env.reference, env.data
    mg = float(mujoco.mj_getTotalmass(env.model)) * G
    env.reset(seed=0, options={"start_frame": 0})
    steps = clipped = 0
    while True:
        t = env.ref_index + 1
        force = kp * (ref.qpos[t, :3] - d.qpos[:3]) + kd * (ref.qvel[t, :3] - d.qvel[:3]) + np.array([0.0, 0.0, mg])
        err = np.zeros(3)
        mujoco.mju_subQuat(err, ref.qpos[t, 3:7], d.qpos[3:7].copy())  # root frame
        rot = d.xmat[1].reshape(3, 3)
        torque = rot @ (kp_rot * err + kd_rot * (ref.qvel[t, 3:6] - d.qvel[3:6]))
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        to_heading = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        residual = np.concatenate([to_heading @ force, to_heading @ torque]) / env.residual_scale
        bound = env.action_space.high[env.num_joint_actions :]
        clipped += int((np.abs(residual) > bound).any())
        action = np.zeros(env.action_space.shape)
        action[env.num_joint_actions :] = np.clip(residual, -bound, bound)
        _, _, terminated, truncated, _ = env.step(action)
        steps += 1
        if terminated or truncated:
            return steps, truncated and not terminated, clipped


#: The paper's servos (kd = 0.2 kp, targets at the next reference angle): with the recipe's
#: feedforward targets the joints carry the reference alone, and ±100 N of steering suffices.
PAPER_SERVOS = {"kd_ratio": 0.2, "feedforward": False}


def test_a_root_wrench_in_range_completes_the_cartwheel():
    env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", **PAPER_SERVOS).unwrapped
    steps, completed, clipped = _root_steering(env)
    assert completed and steps == env.reference.num_frames - 1, steps
    assert clipped == 0


def test_the_old_residual_range_cannot():
    """The same controller clipped to the old ±100 N / 100 N·m range (Box bound 1) falls."""
    env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", residual_scale=100.0, residual_bound=1.0,
                   **PAPER_SERVOS).unwrapped
    steps, completed, clipped = _root_steering(env)
    assert not completed and clipped > 0, (steps, clipped)


def test_spike_detection_on_synthetic_angles():
    """A 3-frame excursion that comes back is a spike; a fast turn that stays is not."""
    from rfc_gym.mocap.spikes import find_spikes, repair_spikes

    fps = 120.0
    t = np.arange(240) / fps
    smooth = 30.0 * np.sin(2 * np.pi * 0.5 * t)  # degrees, ≤ 1.6 rad/s
    glitch = smooth.copy()
    glitch[100:103] += 80.0  # out and back within 25 ms
    values = np.stack([glitch, np.zeros_like(t), np.zeros_like(t)], axis=1)
    assert find_spikes(values, fps) == [(100, 102)]
    fixed, report = repair_spikes({"lfemur": values}, fps, {"lfemur": ("rx", "ry", "rz")}, bones={"lfemur"})
    np.testing.assert_allclose(fixed["lfemur"][:, 0], smooth, atol=0.05)
    assert report["frames"] == 3
    turn = smooth.copy()
    turn[100:] += 80.0  # the same jump, but it stays: a real (if abrupt) change of course
    assert find_spikes(np.stack([turn, 0 * t, 0 * t], axis=1), fps) == []


def test_env_takes_a_segment_and_a_capture_rate():
    env = gym.make("RFCHumanoid-NoResidual-v0", clip="90_02", frames=(66, 150)).unwrapped
    same = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel").unwrapped
    assert env.reference.num_frames == 85
    np.testing.assert_allclose(env.reference.qpos, same.reference.qpos)
    # 88_01 has 202 AMC frames: every 2nd at its 60 fps (101), every 4th if said to be 120 fps (51).
    assert gym.make("RFCHumanoid-NoResidual-v0", clip="88_01").unwrapped.reference.num_frames == 101
    assert gym.make("RFCHumanoid-NoResidual-v0", clip="88_01", capture_fps=120).unwrapped.reference.num_frames == 51
    with pytest.raises(ValueError, match="outside the file, which has 196 frames"):
        gym.make("RFCHumanoid-NoResidual-v0", clip="90_02", frames=(150, 400))
