"""Plot time against curve count (log-log) for warp-clumps on CPU and CUDA and for the peers,
from the JSON files that speed.py writes.

Usage: python benchmarks/plot.py results/speed_cpu.json [results/speed_cuda.json ...] -o results/scaling.png
"""

from __future__ import annotations

import argparse
import json
import sys


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("runs", nargs="+", help="speed.py --json outputs")
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.2), dpi=120)
    for path in args.runs:
        with open(path) as f:
            run = json.load(f)
        rows = [r for r in run["rows"] if r["groom"].startswith("head_hair")]
        curves = [r["curves"] for r in rows]
        label = ("warp-clumps, " + run["device"].split(",")[0] + ("" if "CPU" in run["device"] else " (CUDA)")
                 + f", commit {run['commit']}")
        ax.plot(curves, [r["seconds"] for r in rows], "o-", label=label)
        if "CPU" not in run["device"] and all(r.get("resident_seconds") for r in rows):
            ax.plot(curves, [r["resident_seconds"] for r in rows], "o:", label=label + ", groom resident on the GPU")
        for peer, marker in (("quickbundles", "s--"), ("dbscan", "^--")):
            points = [(r["curves"], r["peers"][peer]["seconds"]) for r in rows if r.get("peers", {}).get(peer)]
            if points:
                ax.plot(*zip(*points), marker,
                        label=f"{'DIPY QuickBundles' if peer == 'quickbundles' else 'scikit-learn DBSCAN'} (CPU)")
    top = max(max(line.get_xdata()) for line in ax.get_lines())
    low = min(min(line.get_xdata()) for line in ax.get_lines())
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("curves (synthetic head hair, 32 points each)")
    ax.set_ylabel("seconds, warm (clustering + selection + width)")
    ax.set_title("time against groom size")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_xlim(low / 1.5, top * 1.5)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
