"""Can the body do it? Inverse dynamics of every registered clip's reference on the humanoid.

Per reference frame, :func:`rfc_gym.mocap.inverse_dynamics.reference_inverse_dynamics` splits the
generalized force M·q̈ + c the motion needs into what the floor can supply (contacts within 1 cm,
forces in their friction pyramids, by non-negative least squares), the joint torques, and the
*root wrench* the body cannot produce (no joint acts there): what a residual force would have to
provide. Printed per clip:

* per joint group (hips, knees, ankles, spine, neck/head, shoulders, elbows, wrists): the 95th
  percentile of |τ| over frames and hinges against the group's torque limit (N·m), and the share
  of hinge-frames above the limit;
* the root wrench's force and torque: mean (the force: comparable with a policy's mean residual
  ``residual_force_total_n``), median and 95th percentile, the force as a multiple of the body's
  weight m·g (N, N·m);
* the root force again with geoms up to 2, 3 and 5 cm above the floor allowed to push on it
  (``--margins``): how much of it is a hand or foot hovering just above its support;
* the root wrench when root torque costs a tenth of root force (``--torque-cost``): the least
  root force the clip needs, i.e. how much of the residual could be a torque instead.

Where the root wrench is a large part of m·g in most frames, the clip is not reachable with joint
torques alone on this body (the contacts cannot supply it); that is what RFC's residual is for.

    RFC_GYM_DATA_DIR=/work/shared/cmu_mocap python benchmarks/feasibility.py [--clips cartwheel backflip]
"""

from __future__ import annotations

import argparse

import numpy as np

from rfc_gym.mocap.asf import read_asf
from rfc_gym.mocap.clips import CLIPS
from rfc_gym.mocap.humanoid import build_humanoid
from rfc_gym.mocap.inverse_dynamics import CONTACT_MARGIN, reference_inverse_dynamics
from rfc_gym.mocap.reference import load_reference

GROUPS = {
    "hips": ("lfemur", "rfemur"),
    "knees": ("ltibia", "rtibia"),
    "ankles": ("lfoot", "rfoot"),
    "spine": ("lowerback", "upperback", "thorax"),
    "neck/head": ("lowerneck", "upperneck", "head"),
    "shoulders": ("lclavicle", "rclavicle", "lhumerus", "rhumerus"),
    "elbows": ("lradius", "rradius"),
    "wrists": ("lwrist", "rwrist"),
}


def inverse_dynamics(clip: str) -> dict:
    """Per-frame generalized forces of ``clip``'s reference: hinge torques (T, nj) N·m, root force
    (T, 3) N and torque (T, 3) N·m (world frame), the hinge table and the body weight (N)."""
    ref = load_reference(clip)
    hum = build_humanoid(read_asf(ref.skeleton_path))
    r = reference_inverse_dynamics(ref, hum)
    return {"ref": ref, "hum": hum, "tau": r.hinge_torque, "root_force": r.root_force,
            "root_torque": r.root_torque, "weight": r.weight}


def report(clip: str, margins: list[float], torque_cost: float) -> None:
    r = inverse_dynamics(clip)
    hum, tau = r["hum"], r["tau"]
    limit = hum.torque_limit
    print(f"\n## {clip} ({r['ref'].num_frames} frames, body weight {r['weight']:.0f} N)\n")
    print("| joint group | p95 |τ| (N·m) | limit (N·m) | hinge-frames over the limit |")
    print("|---|---:|---:|---:|")
    for name, bones in GROUPS.items():
        idx = [i for i, h in enumerate(hum.hinges) if h.bone in bones]
        a = np.abs(tau[:, idx])
        over = float((a > limit[idx]).mean())
        print(f"| {name} | {np.percentile(a, 95):.0f} | {limit[idx].max():.0f} | {100 * over:.0f} % |")
    fn = np.linalg.norm(r["root_force"], axis=1)
    tn = np.linalg.norm(r["root_torque"], axis=1)
    w = r["weight"]
    print(f"\nroot wrench: force mean {fn.mean():.0f} N, median {np.median(fn):.0f} N ({np.median(fn) / w:.2f} m·g), "
          f"p95 {np.percentile(fn, 95):.0f} N ({np.percentile(fn, 95) / w:.2f} m·g); "
          f"torque median {np.median(tn):.0f} N·m, p95 {np.percentile(tn, 95):.0f} N·m")
    # How much of it is a hand or foot hovering just above the floor: the same split with geoms
    # farther from the floor allowed to push on it.
    for margin in margins:
        fn = np.linalg.norm(reference_inverse_dynamics(r["ref"], hum, contact_margin=margin).root_force, axis=1)
        print(f"root force with contacts within {100 * margin:g} cm: mean {fn.mean():.1f} N, median "
              f"{np.median(fn):.1f} N, p95 {np.percentile(fn, 95):.0f} N")
    cheap = reference_inverse_dynamics(r["ref"], hum, torque_cost=torque_cost)
    fn, tn = (np.linalg.norm(v, axis=1) for v in (cheap.root_force, cheap.root_torque))
    print(f"root wrench with root torque at {torque_cost:g}x the cost of force: force mean {fn.mean():.1f} N, "
          f"median {np.median(fn):.1f} N; torque mean {tn.mean():.1f} N·m")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clips", nargs="*", default=list(CLIPS))
    p.add_argument("--margins", nargs="*", type=float, default=[0.02, 0.03, 0.05],
                   help=f"other contact margins (m) to report the root force at (default margin {CONTACT_MARGIN} m)")
    p.add_argument("--torque-cost", type=float, default=0.1,
                   help="relative cost of root torque (N·m) against root force (N) for the last line (default 0.1)")
    args = p.parse_args()
    for clip in args.clips:
        report(clip, args.margins, args.torque_cost)


if __name__ == "__main__":
    main()
