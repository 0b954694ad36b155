"""Attack runs too long for the test suite: reader fuzzing with peak memory, and coincident roots.

    python benchmarks/attack.py fuzz --files 10000            # every reader, 10,000 files each
    python benchmarks/attack.py fuzz --files 2000 --ext .usdc
    python benchmarks/attack.py roots --curves 1000000        # 1M curves at one root vs 1M random

``fuzz`` runs one worker process per reader (under an address-space limit, so a memory bomb
fails there instead of taking the machine). Each worker mutates a seed file of its format
(truncation, overwritten header words and byte runs, count words set to 0xffffffff, appended
junk, spliced chunks, random bytes; for .usda also characters and non-UTF-8 bytes), reads it
with ``read_groom`` and counts the outcomes: read, ``GroomFileError``, or anything else (saved
beside the report for a look). It reports the worker's peak RSS (and its reader children's).
``roots`` times the neighbour search and the whole job on grooms whose roots all coincide, are
duplicated, or are random.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1] / "shared" / "data"
STRAND_SEEDS = {
    ".hair": "ct2hair_samples/Bangs_100.hair", ".data": "ct2hair_samples/Bangs_100.data",
    ".bin": "ct2hair_samples/Bangs_100.bin", ".tfx": "tressfx/sintel_hair.tfx",
    ".ply": "ct2hair_samples/Bangs_100_binary.ply",
}
EXTENSIONS = [".hair", ".data", ".bin", ".tfx", ".ply", ".npz", ".usda", ".usdc"]


def _quiet_warp():
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = 30
    return wp


def seed_bytes(ext: str, work: Path) -> bytes:
    """A valid file of the format: a shared sample, or a small synthetic groom written by the library."""
    if ext in STRAND_SEEDS and (DATA / STRAND_SEEDS[ext]).is_file():
        data = (DATA / STRAND_SEEDS[ext]).read_bytes()
        # keep the seed small so that each read is quick: the mutations, not the size, matter
        return data
    _quiet_warp()
    import warp_clumps as wc

    groom = wc.synthetic.head_hair(60, seed=1).groom
    result = wc.extract_clumps(groom)
    path = work / f"seed{ext}"
    if ext == ".npz":
        wc.write_npz(path, groom, result)
    else:
        wc.write_usd(path, groom, result)
    return path.read_bytes()


def mutate(original: bytes, ext: str, rng: random.Random) -> bytes:
    data = bytearray(original)
    kind = rng.randrange(8)
    if kind == 0 and data:  # truncate
        data = data[: rng.randrange(len(data))]
    elif kind == 1 and data:  # overwrite a few bytes, mostly in the header
        at = rng.randrange(min(len(data), 300)) if rng.random() < 0.7 else rng.randrange(len(data))
        for i in range(at, min(at + rng.randint(1, 8), len(data))):
            data[i] = rng.getrandbits(8)
    elif kind == 2 and len(data) >= 4:  # a count word set to a huge or zero value
        at = rng.randrange(len(data) - 3)
        if rng.random() < 0.5:
            at -= at % 4
        data[at:at + 4] = rng.choice([b"\xff\xff\xff\xff", b"\xff\xff\xff\x7f", b"\x00\x00\x00\x80",
                                      b"\x00\x00\x00\x00", b"\x00\x00\x01\x00"])
    elif kind == 3:  # appended junk
        data += bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64)))
    elif kind == 4 and len(data) > 16:  # a chunk copied over another place
        a, b = sorted(rng.randrange(len(data)) for _ in range(2))
        at = rng.randrange(len(data))
        data[at:at + (b - a)] = data[a:b]
    elif kind == 5:  # random bytes
        data = bytearray(rng.getrandbits(8) for _ in range(rng.randint(0, 400)))
    elif kind == 6 and ext == ".usda" and data:  # characters that keep it text-like
        for _ in range(rng.randint(1, 20)):
            data[rng.randrange(len(data))] = ord(rng.choice("0123456789[](),.-e\"= abc{}"))
    elif data:  # bytes that are not UTF-8, or many scattered bit flips
        for _ in range(rng.randint(1, 12)):
            at = rng.randrange(len(data))
            flipped = data[at] ^ (1 << rng.randrange(8))
            data[at] = rng.choice([0x80, 0xc3, 0xff, 0xfe, 0x00]) if ext == ".usda" else flipped
    return bytes(data)


def _peak_rss_bytes() -> int:
    """Peak RSS of this process, of the children it waited for, and of the last USD reader child
    (crate files are read in a forked child of a forkserver, which this process does not wait for)."""
    from warp_clumps.io import usd

    own = max(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) * 1024
    return max(own, usd.last_reader_peak_rss)


def worker(ext: str, files: int, seed: int, out_dir: Path) -> dict:
    """Read ``files`` mutated files of one format; count outcomes and the peak RSS."""
    _quiet_warp()
    from warp_clumps import GroomError, GroomFileError, read_groom

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        original = seed_bytes(ext, work)
        rng = random.Random(f"{ext}-{seed}")
        outcomes: dict[str, int] = {}
        before = _peak_rss_bytes()
        worst = (0, -1)
        started = time.perf_counter()
        path = work / f"fuzz{ext}"
        for i in range(files):
            payload = mutate(original, ext, rng)
            path.write_bytes(payload)
            # kept where a crash of the worker leaves it
            (out_dir / f"current{ext}").write_bytes(payload)
            try:
                read_groom(path)
                name = "read"
            except GroomFileError:
                name = "GroomFileError"
            except GroomError as exc:
                name = f"GroomError (not GroomFileError): {exc}"[:120]
            except BaseException as exc:  # noqa: BLE001 - every other outcome is what we are looking for
                name = f"{type(exc).__name__}"
            if name not in ("read", "GroomFileError"):
                saved = out_dir / f"fail_{ext[1:]}_{i}{ext}"
                saved.write_bytes(payload)
            outcomes[name] = outcomes.get(name, 0) + 1
            peak = _peak_rss_bytes()
            if peak > worst[0]:
                worst = (peak, i)
            if peak > 1 << 30 and not (out_dir / f"rss_{ext[1:]}{ext}").exists():
                (out_dir / f"rss_{ext[1:]}{ext}").write_bytes(payload)
        return {"ext": ext, "files": files, "seed_bytes": len(original), "outcomes": outcomes,
                "rss_before_mb": before / 2**20, "peak_rss_mb": worst[0] / 2**20, "peak_at_file": worst[1],
                "seconds": time.perf_counter() - started}


def fuzz(args: argparse.Namespace) -> int:
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    limit = int(args.limit_gb * 2**30)

    def limit_memory():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    rows = []
    failed = False
    for ext in args.ext or EXTENSIONS:
        cmd = [sys.executable, __file__, "_worker", ext, str(args.files), str(args.seed), str(out_dir)]
        # usd-core's warnings about the corrupt files (bytes that are not text) go to a log
        with open(out_dir / f"stderr_{ext[1:]}.log", "wb") as log:
            proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=log, preexec_fn=limit_memory, check=False)
        if proc.returncode != 0:
            tail = (out_dir / f"stderr_{ext[1:]}.log").read_bytes()[-400:].decode("utf-8", "replace")
            row = {"ext": ext, "error": f"worker exit {proc.returncode}: {tail}"}
            failed = True
        else:
            row = json.loads(proc.stdout.decode().strip().splitlines()[-1])
            bad = {k: v for k, v in row["outcomes"].items() if k not in ("read", "GroomFileError")}
            failed |= bool(bad) or row["peak_rss_mb"] >= 1024
        rows.append(row)
        print(json.dumps(row), flush=True)
    (out_dir / "fuzz.json").write_text(json.dumps(rows, indent=1))
    return 1 if failed else 0


def roots(args: argparse.Namespace) -> int:
    wp = _quiet_warp()
    import warp_clumps as wc
    from warp_clumps.device_groom import upload_groom
    from warp_clumps.neighbours import nearest_roots

    n = args.curves
    head = wc.synthetic.head_hair(n, seed=0).groom
    roots = head.roots.astype(np.float64)
    point_curve = head.curve_index_per_point

    def with_roots(new_roots: np.ndarray) -> wc.Groom:
        """The head's curves, each moved so that its root lies at ``new_roots``."""
        moved = head.points.astype(np.float64) + (new_roots - roots)[point_curve]
        return wc.Groom(moved.astype(np.float32), head.curve_vertex_counts)

    # the same curves (so the same work after the neighbour search) with roots as they grew,
    # all at the origin (as before a transform), every root twice (curves duplicated on export:
    # the first half's roots repeated), half of them at the origin
    half = n // 2
    layouts = {
        "random": lambda: head,
        "one_root": lambda: with_roots(np.zeros_like(roots)),
        "each_twice": lambda: with_roots(np.repeat(roots[: n - half], 2, axis=0)[:n]),
        "half_at_one_root": lambda: with_roots(np.concatenate([np.zeros((half, 3)), roots[half:]])),
    }
    for name, make in layouts.items():
        groom = make()
        dg = upload_groom(groom, args.device)
        nearest_roots(dg, 16)  # compile and warm up
        wp.synchronize()
        t0 = time.perf_counter()
        nearest_roots(dg, 16)
        wp.synchronize()
        t1 = time.perf_counter()
        stages: dict[str, float] = {}
        last = [time.perf_counter()]

        def progress(stage: str, fraction: float, stages=stages, last=last) -> None:
            now = time.perf_counter()
            stages[stage] = stages.get(stage, 0.0) + now - last[0]
            last[0] = now

        print(json.dumps({"layout": name, "curves": n, "neighbours_s": round(t1 - t0, 3)}), flush=True)
        t1 = last[0] = time.perf_counter()
        result = wc.extract_clumps(dg, progress=progress) if not args.neighbours_only else None
        t2 = time.perf_counter()
        print(json.dumps({"layout": name, "curves": n, "device": args.device,
                          "job_s": None if result is None else round(t2 - t1, 3),
                          "clumps": None if result is None else result.clump_count,
                          "stages_s": {k: round(v, 3) for k, v in stages.items()}}), flush=True)
    return 0


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "_worker":
        ext, files, seed, out_dir = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), Path(sys.argv[5])
        print(json.dumps(worker(ext, files, seed, out_dir)))
        return 0
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    f = sub.add_parser("fuzz", help="fuzz every reader")
    f.add_argument("--files", type=int, default=10000)
    f.add_argument("--ext", action="append", choices=EXTENSIONS)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--limit-gb", type=float, default=6.0, help="address-space limit of each worker")
    f.add_argument("--out", default=os.path.join(tempfile.gettempdir(), "warp_clumps_attack"))
    r = sub.add_parser("roots", help="coincident, duplicated and random roots")
    r.add_argument("--curves", type=int, default=1000000)
    r.add_argument("--device", default="cpu")
    r.add_argument("--neighbours-only", action="store_true")
    args = parser.parse_args()
    return fuzz(args) if args.command == "fuzz" else roots(args)


if __name__ == "__main__":
    sys.exit(main())
