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


def test_register_caps_from_the_environment_keep_valid_entries_only(caplog):
    from warp_clumps.kernels.registers import caps_from

    caps = caps_from(" slab_sums = 0, relabel_and_finish_clumps=32,,bogus=40,edge_costs=x,hook_and_merge=16,"
                     "nearest_grouped_roots=256,listed_slice_distances=64,slab_sum=80,relabel_and_finish_clumps=40,"
                     "member_spread=1_00,accumulate_members=\u0666\u0664,start_round=24")
    assert caps == {"slab_sums": 0, "relabel_and_finish_clumps": 32, "listed_slice_distances": 64, "start_round": 24}
    messages = [record.getMessage() for record in caplog.records]
    assert sum("left out" in message for message in messages) == 8
    assert any("did you mean slab_sums?" in message for message in messages)
    assert any("relabel_and_finish_clumps is given a cap already (32)" in message for message in messages)
