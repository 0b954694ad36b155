"""Time the copy of a 1M-curve groom to cuda:0 against the whole of upload_groom.

Usage (from the project root, on a machine with CUDA): python benchmarks/upload_profile.py
"""

import sys
import time

sys.path.insert(0, "benchmarks")
import common  # noqa: E402

wp = common.quiet_warp()
import warp_clumps as wc  # noqa: E402
from warp_clumps.device_groom import upload_groom  # noqa: E402

groom = wc.synthetic.head_hair(1000000, seed=0, points_per_curve=(32, 32)).groom
for _ in range(3):
    wp.synchronize_device("cuda:0")
    start = time.perf_counter()
    wp.array(groom.points, dtype=wp.vec3, device="cuda:0")
    wp.synchronize_device("cuda:0")
    copied = time.perf_counter()
    upload_groom(groom, "cuda:0")
    wp.synchronize_device("cuda:0")
    done = time.perf_counter()
    print(f"copy points {copied - start:.3f} s, upload_groom {done - copied:.3f} s")
