import time, sys
sys.path.insert(0, 'benchmarks')
import common
wp = common.quiet_warp()
import warp_clumps as wc
from warp_clumps.device_groom import upload_groom
g = wc.synthetic.head_hair(1000000, seed=0, points_per_curve=(32, 32)).groom
for i in range(3):
    wp.synchronize_device("cuda:0"); t = time.perf_counter()
    a = wp.array(g.points, dtype=wp.vec3, device="cuda:0"); wp.synchronize_device("cuda:0"); t1 = time.perf_counter()
    dg = upload_groom(g, "cuda:0"); wp.synchronize_device("cuda:0"); t2 = time.perf_counter()
    mn = g.points.min(axis=0); t3 = time.perf_counter()
    print(f"copy points {t1-t:.3f}s upload_groom {t2-t1:.3f}s numpy min {t3-t2:.3f}s")
