"""CPU/CUDA parity: run the job on a fixed set of grooms on one device and save the decisions
(clump ids, selected guides, generated guide points); compare a saved run with another device.

The GPU machine's Warp has no CPU compiler, so the two halves run on two machines:

    python benchmarks/parity.py --device cuda:0 --save OUT      # on the GPU machine
    python benchmarks/parity.py --device cpu --compare OUT      # here

The same pair of commands, run at two commits on one machine, checks that a change left every
decision as it was; ``--random N`` adds N seeded random small grooms with random parameters
(and N / 5 with random guide budgets).

Exit status 0 only when every clump id and every guide choice is identical.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys

import numpy as np
from common import DATA, device_name, quiet_warp

# grooms of more curves than this are saved in files of their own (see save_decisions)
LARGE_CURVES = 200_000


def grooms(large: bool = False, random_cases: int = 0):
    """(name, groom, parameters) of every case: fixed grooms with defaults, then seeded random
    small grooms with random parameters (the same list on every machine)."""
    from warp_clumps import read_groom, synthetic

    out = [(f"{kind}_3000", synthetic.make_groom(kind, 3000, seed=7).groom, {}) for kind in synthetic.KINDS]
    out.append(("head_hair_50000", synthetic.head_hair(50000, seed=3).groom, {}))
    if large:
        out.append(("head_hair_1000000", synthetic.head_hair(1000000, seed=0, points_per_curve=(32, 32)).groom, {}))
    for name in ("tressfx/ponytail_side.tfx", "ct2hair_samples/Curly_100.ply"):
        if (DATA / name).exists():
            out.append((name.split("/")[-1], read_groom(DATA / name), {}))
    rng = np.random.default_rng(7)
    kinds = sorted(synthetic.KINDS)
    for case in range(random_cases):
        kind, count = kinds[case % len(kinds)], int(rng.integers(40, 1500))
        groom = synthetic.make_groom(kind, count, seed=int(rng.integers(1 << 30))).groom
        params = {"threshold": float(rng.choice([0.01, 0.03, 0.06, 0.1, 0.2])),
                  "min_clump_size": int(rng.choice([1, 2, 5, 12, 40])),
                  "max_member_distance": float(rng.choice([0.0, 0.02, 0.05, 0.1])),
                  "neighbours": int(rng.choice([4, 8, 16, 24]))}
        out.append((f"random_{case}_{kind}_{count}", groom, params))
    # a fifth as many budgets (their own stream, so the cases above stay as they were), with
    # planes binning on every other one
    rng = np.random.default_rng(11)
    for case in range(random_cases // 5):
        kind, count = kinds[case % len(kinds)], int(rng.integers(60, 1500))
        groom = synthetic.make_groom(kind, count, seed=int(rng.integers(1 << 30))).groom
        params = {"clump_count": max(1, count // int(rng.choice([5, 12, 20, 50]))),
                  "min_clump_size": int(rng.choice([1, 2, 5])),
                  "generate_binning": "planes" if case % 2 else "arc"}
        out.append((f"budget_{case}_{kind}_{count}", groom, params))
    return out


# grooms whose replayed call differed from the host groom's result (parity --replay)
REPLAY_FAILURES: list[str] = []
REPLAYED_FIELDS = ("clumpid", "guideid", "is_guide", "clump_width", "clump_radius", "member_distance")


def replay_differs(groom, device, params, want) -> list[str]:
    """The result fields in which the third call on the groom uploaded once (a replay of the
    second's recording, see warp_clumps.replay) differs from ``want``, the call on the host groom."""
    from warp_clumps import extract_clumps, upload_groom

    resident = upload_groom(groom, device)
    for _ in range(3):
        got = extract_clumps(resident, **params)
    differ = [name for name in REPLAYED_FIELDS if not np.array_equal(getattr(got, name), getattr(want, name))]
    return differ + ([] if np.array_equal(got.guides.points, want.guides.points) else ["guide points"])


def decisions(groom, device, params, replay: bool = False):
    from warp_clumps import extract_clumps

    selected = extract_clumps(groom, device=device, **params)
    if replay:
        differ = replay_differs(groom, device, params, selected)
        print(f"    replayed call: {'identical' if not differ else 'DIFFERS in ' + ', '.join(differ)}")
        REPLAY_FAILURES.extend(differ[:1])
    generated = extract_clumps(groom, device=device, mode="generate", **params)
    return {"clumpid": selected.clumpid, "guideid": selected.guideid, "clump_radius": selected.clump_radius,
            "generated_clumpid": generated.clumpid, "generated_points": generated.guides.points,
            "clump_width": selected.clump_width, "member_distance": selected.member_distance}


def save_decisions(folder: str, saved: dict) -> None:
    """``saved`` compressed into ``folder``: the grooms of at most ``LARGE_CURVES`` curves in
    ``decisions.npz``, each larger one in its own ``decisions_<name>.npz`` (a GPU machine sends
    back files of at most 16 MiB: the 1M groom's arrays alone are over 20 MB uncompressed)."""
    os.makedirs(folder, exist_ok=True)
    large = {key.split("/")[0] for key, value in saved.items()
             if key.endswith("/clumpid") and value.shape[0] > LARGE_CURVES}
    np.savez_compressed(os.path.join(folder, "decisions.npz"),
                        **{key: value for key, value in saved.items() if key.split("/")[0] not in large})
    for name in sorted(large):
        np.savez_compressed(os.path.join(folder, f"decisions_{name}.npz"),
                            **{key: value for key, value in saved.items() if key.split("/")[0] == name})


def load_decisions(folder: str) -> dict:
    """The arrays :func:`save_decisions` wrote into ``folder``, in one mapping."""
    reference = {}
    for path in sorted(glob.glob(os.path.join(folder, "decisions*.npz"))):
        with np.load(path) as data:
            reference.update({key: data[key] for key in data.files})
    if not reference:
        raise SystemExit(f"no decisions*.npz in {folder}")
    return reference


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--large", action="store_true", help="add a 1M-curve groom")
    parser.add_argument("--random", type=int, default=0, metavar="N",
                        help="add N seeded random small grooms with random parameters")
    parser.add_argument("--replay", action="store_true",
                        help="also check that a replayed call on each groom uploaded once gives the host result")
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", metavar="DIR")
    group.add_argument("--compare", metavar="DIR")
    args = parser.parse_args()
    quiet_warp()
    print(f"device: {device_name(args.device)}")
    failures = 0
    saved = {}
    reference = load_decisions(args.compare) if args.compare else None
    for name, groom, params in grooms(args.large, args.random):
        got = decisions(groom, args.device, params, args.replay)
        if args.save:
            saved.update({f"{name}/{key}": value for key, value in got.items()})
            print(f"{name}: {groom.curve_count} curves, {len(np.unique(got['clumpid']))} clumps")
            continue
        if f"{name}/clumpid" not in reference:
            print(f"{name}: not in the saved run")
            failures += 1
            continue
        other = {key: reference[f"{name}/{key}"] for key in got if f"{name}/{key}" in reference}
        same_ids = np.array_equal(got["clumpid"], other["clumpid"])
        same_guides = np.array_equal(got["guideid"], other["guideid"])
        same_generated = np.array_equal(got["generated_clumpid"], other["generated_clumpid"])
        point_gap = (float(np.abs(got["generated_points"] - other["generated_points"]).max())
                     if same_generated else float("nan"))
        width_gap = float(np.abs(got["clump_width"] - other["clump_width"]).max()) if same_guides else float("nan")
        radius_gap = float(np.abs(got["clump_radius"] - other["clump_radius"]).max()) if same_guides else float("nan")
        spread_gap = (float(np.abs(got["member_distance"] - other["member_distance"]).max())
                      if same_ids and "member_distance" in other else float("nan"))
        ok = same_ids and same_guides and same_generated
        failures += not ok
        print(f"{name}: clump ids {'identical' if same_ids else 'DIFFER'}, selected guides "
              f"{'identical' if same_guides else 'DIFFER'}, generate-mode ids "
              f"{'identical' if same_generated else 'DIFFER'}; "
              f"generated points max gap {point_gap:.2e}, width max gap {width_gap:.2e}, radius max gap "
              f"{radius_gap:.2e}, member distance max gap {spread_gap:.2e}")
    if args.save:
        save_decisions(args.save, saved)
    if args.replay:
        print(f"replayed calls differing from the host groom's: {len(REPLAY_FAILURES)}")
    return 1 if failures or REPLAY_FAILURES else 0


if __name__ == "__main__":
    sys.exit(main())
