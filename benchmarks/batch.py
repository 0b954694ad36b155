"""Batch throughput on Dask: the same grooms with 1 worker and with N workers, back to back.

Writes ``--grooms`` synthetic head-hair grooms of ``--curves`` curves (and, with
``--frames``, one animated USD groom of ``--animated-curves`` curves moving over that
many frames) into a scratch folder, then for each worker count starts an embedded
cluster (``warp_clumps.batch.start_cluster``), warms every worker with one small item
(imports and Warp's kernel load, which each worker process pays once), and times
``run_batch`` over all the grooms (and the animated one). Reports items per second and
the ratio of each worker count to one worker.

Usage: python benchmarks/batch.py [--grooms 20] [--curves 20000] [--workers 1,2]
                                  [--frames 0] [--animated-curves 20000] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time

import numpy as np
from common import commit, device_name, quiet_warp, stamp


def write_animated(path: str, groom, frames: int) -> None:
    """The groom turning about z and sliding, one time sample of its points per frame."""
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Z")
    root = UsdGeom.Xform.Define(stage, "/groom")
    stage.SetDefaultPrim(root.GetPrim())
    curves = UsdGeom.BasisCurves.Define(stage, "/groom/hair")
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(groom.curve_vertex_counts))
    attr = curves.CreatePointsAttr()
    points = groom.points.astype(np.float64)
    for f in range(frames):
        a = 0.02 * f
        rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        attr.Set(Vt.Vec3fArray.FromNumpy((points @ rot.T + [0.1 * f, 0.0, 0.0]).astype(np.float32)), f + 1)
    stage.GetRootLayer().Save()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grooms", type=int, default=20)
    parser.add_argument("--curves", type=int, default=20000)
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--frames", type=int, default=0,
                        help="frames of an animated groom added to the batch (0: none)")
    parser.add_argument("--animated-curves", type=int, default=20000)
    parser.add_argument("--json")
    args = parser.parse_args()
    quiet_warp()
    import warp_clumps as wc
    from warp_clumps.batch import run_batch, start_cluster

    scratch = tempfile.mkdtemp(prefix="warp_clumps_batch_")
    try:
        inputs = os.path.join(scratch, "in")
        os.makedirs(inputs)
        for i in range(args.grooms):
            wc.write_npz(os.path.join(inputs, f"groom_{i:03d}.npz"),
                         wc.synthetic.make_groom("head_hair", args.curves, seed=i).groom)
        patterns = [os.path.join(inputs, "*.npz")] if args.grooms else []
        if args.frames:
            animated = os.path.join(inputs, "animated.usdc")
            write_animated(animated, wc.synthetic.make_groom("head_hair", args.animated_curves, seed=99).groom,
                           args.frames)
            patterns.append(animated)
        warm = os.path.join(scratch, "warm.npz")
        wc.write_npz(warm, wc.synthetic.make_groom("head_hair", 500, seed=0).groom)
        rows = []
        for count in [int(w) for w in args.workers.split(",")]:
            client, cluster = start_cluster(count, device="cpu")
            try:
                # each worker imports warp-clumps and loads the kernels once; not part of the throughput
                warmups = [client.submit(_warm_worker, warm, pure=False, workers=[w]) for w in client.nthreads()]
                client.gather(warmups)
                out = os.path.join(scratch, f"out{count}")
                load_before = os.getloadavg()[0]
                started = time.perf_counter()
                summary = run_batch(patterns, out, client=client)
                seconds = time.perf_counter() - started
                load_after = os.getloadavg()[0]
            finally:
                client.close()
                cluster.close()
            assert summary.exit_code == 0, summary.failed
            frames = sum(e.get("frames", 0) for e in summary.entries)
            per_item = float(np.mean([e["seconds"]["total"] for e in summary.entries]))
            per_item_cpu = float(np.mean([e["seconds"]["cpu"] for e in summary.entries]))
            stages = {k: float(np.mean([e["seconds"].get(k, 0.0) for e in summary.entries]))
                      for k in summary.entries[0]["seconds"]}
            rows.append({"workers": count, "seconds": seconds, "items": len(summary.entries), "frames": frames,
                         "items_per_second": len(summary.entries) / seconds, "mean_item_seconds": per_item,
                         "mean_item_cpu_seconds": per_item_cpu,
                         "mean_item_stage_seconds": stages,
                         "load_before": load_before, "load_after": load_after})
            print(f"{count} workers: {len(summary.entries)} items ({frames} frames) in {seconds:.2f} s, "
                  f"{len(summary.entries) / seconds:.2f} items/s; mean item {per_item:.2f} s on its worker "
                  f"({per_item_cpu:.2f} s of CPU); "
                  f"1-min load average {load_before:.1f} before, {load_after:.1f} after; stages "
                  + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()), flush=True)
        base = rows[0]["seconds"]
        for row in rows:
            row["speedup_over_first"] = base / row["seconds"]
        print("speedup over", rows[0]["workers"], "worker(s):",
              ", ".join(f"{r['workers']} workers {r['speedup_over_first']:.2f}x" for r in rows))
        report = {"commit": commit(), "when": stamp(), "device": device_name("cpu"), "grooms": args.grooms,
                  "curves": args.curves, "frames": args.frames, "animated_curves": args.animated_curves,
                  "rows": rows}
        if args.json:
            with open(args.json, "w") as f:
                json.dump(report, f, indent=2)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _warm_worker(path: str) -> int:
    """One small job on a worker: imports, kernel loads and first launches."""
    import warp_clumps as wc
    from warp_clumps.batch import _worker_device

    device = _worker_device("cpu")
    return wc.extract_clumps(wc.read_groom(path), device=device).clump_count


if __name__ == "__main__":
    main()
