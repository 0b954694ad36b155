"""CPU and CUDA make the same decisions (runs only where a CUDA device exists)."""

import numpy as np
import pytest
import warp as wp

from warp_clumps import extract_clumps, synthetic

pytestmark = pytest.mark.skipif(wp.get_cuda_device_count() == 0, reason="no CUDA device")


@pytest.mark.parametrize("kind", sorted(synthetic.KINDS))
def test_cpu_and_cuda_give_identical_clumps_and_guides(kind):
    groom = synthetic.make_groom(kind, 3000, seed=7).groom
    cpu = extract_clumps(groom, device="cpu")
    cuda = extract_clumps(groom, device="cuda:0")
    np.testing.assert_array_equal(cpu.clumpid, cuda.clumpid)
    np.testing.assert_array_equal(cpu.guideid, cuda.guideid)
    np.testing.assert_allclose(cpu.clump_width, cuda.clump_width, rtol=1e-4, atol=1e-6)
