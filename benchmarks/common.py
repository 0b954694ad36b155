"""Shared helpers of the benchmark scripts."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("WARP_CLUMPS_DATA", ROOT.parent / "shared" / "data"))
REAL_GROOMS = [
    "ct2hair_samples/Bangs_100.hair",
    "ct2hair_samples/Curly_100.ply",
    "tressfx/ponytail_back.tfx",
    "tressfx/ponytail_front_top.tfx",
    "tressfx/ponytail_side.tfx",
    "tressfx/ponytail_tail.tfx",
    "tressfx/sintel_hair.tfx",
]


def quiet_warp():
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = 30
    wp.init()
    return wp


def device_name(device: str) -> str:
    import warp as wp

    if device.startswith("cuda"):
        return wp.get_device(device).name
    return f"{platform.processor() or platform.machine()} CPU, {os.cpu_count()} cores (Warp CPU backend, one thread)"


def commit() -> str:
    if os.environ.get("WARP_CLUMPS_COMMIT"):
        return os.environ["WARP_CLUMPS_COMMIT"]
    try:
        return subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True).strip()
    except Exception:
        return "unknown"


def stamp() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def real_grooms():
    """(name, groom) of the real grooms in shared/data that exist here."""
    from warp_clumps import read_groom

    out = []
    for name in REAL_GROOMS:
        path = DATA / name
        if path.exists():
            out.append((name.split("/")[-1], read_groom(path)))
    # the four ponytail parts together make one groom
    parts = [g for n, g in out if n.startswith("ponytail")]
    if len(parts) == 4:
        from warp_clumps import Groom

        out.append(("ponytail (4 parts)", Groom(np.concatenate([g.points for g in parts]),
                                                np.concatenate([g.curve_vertex_counts for g in parts]))))
    return out
