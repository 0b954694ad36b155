"""Optional check that Blender reads what write_usd writes (run with a Python that has bpy).

    python tests/blender_import_check.py OUT.usda

Imports the file with bpy.ops.wm.usd_import and prints, for the groom curves and the guides,
the attributes Blender created with their domains. Exits non-zero when clumpid, guideid,
guide_curve_index or displayColor is missing on the curves, or clumpwidth on the guides.
"""

import sys

import bpy


def main(path: str) -> int:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    curves = [o for o in bpy.data.objects if o.type == "CURVES"]
    if not curves:
        print("no hair Curves object was imported")
        return 1
    missing = []
    for obj in curves:
        attrs = {a.name: a.domain for a in obj.data.attributes}
        print(obj.name, len(obj.data.curves), "curves:", sorted(f"{k}:{v}" for k, v in attrs.items()))
        wanted = ["clumpwidth"] if "guides" in obj.name else ["clumpid", "guideid", "guide_curve_index", "displayColor"]
        missing += [f"{obj.name}.{w}" for w in wanted if w not in attrs]
    if missing:
        print("missing:", ", ".join(missing))
        return 1
    print("all attributes present")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[-1]))
