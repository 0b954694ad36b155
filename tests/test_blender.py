"""Blender reads the USD that write_usd writes (optional: skips where bpy is not installed)."""

import pytest

from warp_clumps import extract_clumps, synthetic, write_usd

bpy = pytest.importorskip("bpy")


def test_blender_imports_clump_and_guide_attributes(tmp_path):
    import blender_import_check

    sg = synthetic.head_hair(500, seed=1)
    path = tmp_path / "groom.usda"
    write_usd(path, sg.groom, extract_clumps(sg.groom))
    assert blender_import_check.main(str(path)) == 0
