"""Speed, scaling and memory of the whole job and of each stage, with the peers on the CPU.

For each groom size (synthetic head hair, 32 points a curve, and one real groom) it reports the
warm time of the whole job (clustering, guide selection, width) and of each stage, from a groom
in host memory and from one already on the device (``upload_groom`` once, then the job), the peak
memory against the input size, and clump quality (ARI against the known clumps). Cold start
(first call in a fresh process, with and without Warp's kernel cache) is measured in
subprocesses. On the CPU it also runs DIPY QuickBundles and scikit-learn DBSCAN on the same
curves resampled the same way (16 points), their parameter chosen by a small sweep on ARI.

Usage: python benchmarks/speed.py [--device cpu|cuda:0] [--sizes 10000,100000,1000000]
                                  [--peers] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from common import DATA, commit, device_name, quiet_warp, stamp

HERE = os.path.dirname(os.path.abspath(__file__))


def _rss_bytes(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field):
                return int(line.split()[1]) * 1024
    return 0


def reset_peak_rss() -> None:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


class StageClock:
    """Progress callback that records when each stage ends (after a device sync)."""

    def __init__(self, wp, device):
        self.wp, self.device = wp, device
        self.marks: list[tuple[str, float]] = []
        self.start = 0.0

    def begin(self):
        self.wp.synchronize_device(self.device)
        self.marks = []
        self.start = time.perf_counter()

    def __call__(self, stage, fraction):
        if fraction >= 1.0:
            self.wp.synchronize_device(self.device)
            self.marks.append((stage, time.perf_counter()))

    def stages(self):
        out, last = {}, self.start
        for stage, t in self.marks:
            out[stage] = out.get(stage, 0.0) + t - last
            last = t
        return out


def run_ours(groom, device, repeats):
    wp = quiet_warp()
    from warp_clumps import extract_clumps, upload_groom

    clock = StageClock(wp, device)
    if device.startswith("cuda"):
        base = wp.get_mempool_used_mem_current(device)
    extract_clumps(groom, device=device, progress=clock)  # compile and warm up
    if device.startswith("cuda"):
        peak = wp.get_mempool_used_mem_high(device) - base
    best, best_stages, result = None, None, None
    for _ in range(repeats):
        clock.begin()
        result = extract_clumps(groom, device=device, progress=clock)
        elapsed = time.perf_counter() - clock.start
        if best is None or elapsed < best:
            best, best_stages = elapsed, clock.stages()
    # the groom already on the device (uploaded once, as a pipeline running several parameter
    # sets would): the same job without the copy from host memory
    resident = upload_groom(groom, device)
    best_resident, resident_stages = None, None
    for _ in range(repeats):
        clock.begin()
        same = extract_clumps(resident, progress=clock)
        elapsed = time.perf_counter() - clock.start
        if best_resident is None or elapsed < best_resident:
            best_resident, resident_stages = elapsed, clock.stages()
    assert np.array_equal(same.clumpid, result.clumpid)
    del resident
    if not device.startswith("cuda"):
        peak = cpu_peak_memory(groom)
    return best, best_stages, best_resident, resident_stages, peak, result


def cpu_peak_memory(groom) -> int:
    """Peak resident memory the job adds on the CPU, measured in a fresh process: the high-water
    mark of one call minus the resident size just before it (groom already in memory)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "groom.npz")
        np.savez(path, points=groom.points, counts=groom.curve_vertex_counts)
        code = ("import sys; sys.path.insert(0, %r); import numpy as np, speed, common; wp = common.quiet_warp(); "
                "import warp_clumps as wc; d = np.load(%r); g = wc.Groom(d['points'], d['counts']); "
                "wc.extract_clumps(wc.synthetic.head_hair(200).groom); before = speed._rss_bytes('VmRSS'); "
                "speed.reset_peak_rss(); wc.extract_clumps(g); print(speed._rss_bytes('VmHWM') - before)"
                % (HERE, path))
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=3600)
        try:
            return int(out.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            return -1


def cold_start(device: str, cache_dir: str) -> float:
    # import, Warp's start-up and the first call count; making the synthetic groom does not
    code = ("import time; t=time.perf_counter(); import warp as wp; wp.config.quiet=True; wp.config.log_level=30; "
            "wp.config.kernel_cache_dir=%r; import warp_clumps as wc; g0=time.perf_counter(); "
            "g=wc.synthetic.head_hair(10000).groom; g1=time.perf_counter(); wc.extract_clumps(g, device=%r); "
            "print(time.perf_counter()-t-(g1-g0))" % (cache_dir, device))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900)
    return float(out.stdout.strip().splitlines()[-1])


def resampled_curves(groom, samples=16):
    quiet_warp()
    from warp_clumps.clustering import resample
    from warp_clumps.device_groom import upload_groom

    dg = upload_groom(groom, "cpu")
    rows = resample(dg, samples).samples.numpy().astype(np.float32)
    return rows[dg.curve_rank_host]  # device rows are in root order; the peers get the groom's order


def run_peers(groom, truth, ari):
    """QuickBundles and DBSCAN with a small parameter sweep; the best ARI's time is reported."""
    curves = resampled_curves(groom)
    length = np.linalg.norm(np.diff(curves, axis=1), axis=2).sum(1)
    scale = float(np.median(length))
    out = {}
    try:
        from dipy.segment.clustering import QuickBundles
        from dipy.segment.featurespeed import ResampleFeature
        from dipy.segment.metricspeed import AveragePointwiseEuclideanMetric

        metric = AveragePointwiseEuclideanMetric(feature=ResampleFeature(nb_points=16))
        streamlines = [c.astype(np.float64) for c in curves]
        best = None
        for rel in (0.02, 0.04, 0.08):
            start = time.perf_counter()
            clusters = QuickBundles(threshold=rel * scale, metric=metric).cluster(streamlines)
            seconds = time.perf_counter() - start
            labels = np.empty(len(curves), np.int64)
            for k, cluster in enumerate(clusters):  # peer's output format: a list of index lists
                labels[np.asarray(cluster.indices)] = k
            score = ari(truth, labels)
            if best is None or score > best["ari"]:
                best = {"ari": score, "seconds": seconds, "threshold": rel * scale, "clusters": len(clusters)}
        out["quickbundles"] = best
    except ImportError:
        out["quickbundles"] = None
    try:
        from sklearn.cluster import DBSCAN

        flat = curves.reshape(len(curves), -1) / np.sqrt(curves.shape[1])
        best = None
        for rel in (0.02, 0.04, 0.08):
            start = time.perf_counter()
            labels = DBSCAN(eps=rel * scale, min_samples=5).fit_predict(flat)
            seconds = time.perf_counter() - start
            noise = labels < 0
            labels[noise] = labels.max() + 1 + np.arange(noise.sum())
            score = ari(truth, labels)
            if best is None or score > best["ari"]:
                best = {"ari": score, "seconds": seconds, "eps": rel * scale}
        out["dbscan"] = best
    except ImportError:
        out["dbscan"] = None
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="10000,100000,1000000")
    parser.add_argument("--points", type=int, default=32, help="points per synthetic curve")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--peers", action="store_true",
                        help="also run QuickBundles and DBSCAN (CPU, up to 100k curves)")
    parser.add_argument("--cold", action="store_true", help="measure cold start in subprocesses")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    quiet_warp()
    from warp_clumps import read_groom, synthetic
    from warp_clumps.metrics import adjusted_rand_index

    device = args.device
    report = {"device": device_name(device), "date": stamp(), "commit": commit(), "rows": []}
    print(f"# speed, {report['date']}, commit {report['commit']}, device: {report['device']}")
    if args.cold:
        with tempfile.TemporaryDirectory() as cache:
            report["cold_empty_cache_s"] = cold_start(device, cache)
            report["cold_warm_cache_s"] = cold_start(device, cache)
        print(f"cold start, 10k curves, first call in a new process: {report['cold_empty_cache_s']:.2f} s with an "
              f"empty kernel cache, {report['cold_warm_cache_s']:.2f} s with a warm one")
    grooms = []
    for size in [int(s) for s in args.sizes.split(",") if s]:
        sg = synthetic.head_hair(size, seed=0, points_per_curve=(args.points, args.points))
        grooms.append((f"head_hair {size}", sg.groom, sg.truth_labels()))
    real = DATA / "tressfx/ponytail_side.tfx"
    if real.exists():
        grooms.append(("ponytail_side.tfx", read_groom(real), None))
    header = (f"{'groom':<22} {'curves':>8} {'points':>9} {'warm s':>8} {'us/curve':>8} {'resident s':>10} "
              f"{'peak/in':>7} {'ARI':>6}  stages (s), then stages with the groom resident (s)")
    print(header)
    for name, groom, truth in grooms:
        seconds, stages, resident, resident_stages, peak, result = run_ours(groom, device, args.repeats)
        input_bytes = groom.points.nbytes + groom.curve_vertex_counts.nbytes
        ari = adjusted_rand_index(truth, result.clumpid) if truth is not None else None
        row = {"groom": name, "curves": groom.curve_count, "points": groom.point_count, "seconds": seconds,
               "stages": stages, "resident_seconds": resident, "resident_stages": resident_stages,
               "peak_bytes": peak, "input_bytes": input_bytes, "ari": ari, "clumps": result.clump_count}
        stage_text = " ".join(f"{k}={v:.4f}" for k, v in stages.items())
        resident_text = " ".join(f"{k}={v:.4f}" for k, v in resident_stages.items())
        print(f"{name:<22} {groom.curve_count:>8} {groom.point_count:>9} {seconds:>8.4f} "
              f"{seconds / groom.curve_count * 1e6:>8.2f} {resident:>10.4f} {peak / input_bytes:>7.2f} "
              f"{'' if ari is None else f'{ari:.3f}':>6}  {stage_text}\n{'':>22}   resident: {resident_text}",
              flush=True)
        if args.peers and truth is not None and groom.curve_count <= 100000:
            peers = run_peers(groom, truth, adjusted_rand_index)
            row["peers"] = peers
            for peer, figures in peers.items():
                if figures:
                    print(f"    {peer:<14} {figures['seconds']:>8.3f} s  ARI {figures['ari']:.3f}  "
                          f"ours is {figures['seconds'] / seconds:.1f}x faster", flush=True)
        report["rows"].append(row)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
