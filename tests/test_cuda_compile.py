"""Every kernel module compiles for CUDA (sm_90) on a machine with no GPU, through Warp's NVRTC
ahead-of-time path: the CPU runs in CI never compile the CUDA side of a native snippet
(``kernels/reduce.py``) or a kernel's register cap, which only CUDA builds read."""

import importlib

import pytest
import warp as wp

MODULES = ("agglomerate", "centroid", "device_groom", "extract", "generate", "labels", "link", "neighbours",
           "replay", "resample", "select", "width")


@pytest.fixture(scope="module")
def aot_available(tmp_path_factory):
    probe = importlib.import_module("warp_clumps.kernels.replay")
    try:
        wp.compile_aot_module(probe, device=None, arch=90, module_dir=tmp_path_factory.mktemp("probe"))
    except Exception as error:  # no NVRTC in this Warp build
        pytest.skip(f"Warp cannot compile CUDA code here: {error}")


@pytest.mark.parametrize("name", MODULES)
def test_kernel_module_compiles_for_cuda(aot_available, tmp_path, name):
    module = importlib.import_module(f"warp_clumps.kernels.{name}")
    cubins = wp.compile_aot_module(module, device=None, arch=90, module_dir=tmp_path)
    assert cubins and all(path.stat().st_size > 0 for path in cubins)
