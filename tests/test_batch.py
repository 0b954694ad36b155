"""Batches on a 2-worker Dask LocalCluster, and animated grooms (rest-frame clumps, guides per frame)."""

import dataclasses
import glob
import hashlib
import json
import logging
import os
import shutil
import sys

import numpy as np
import pytest

import warp_clumps as wc
from warp_clumps import animated
from warp_clumps.batch import MANIFEST_NAME, collect_items, run_batch, start_cluster

distributed = pytest.importorskip("distributed")

GROOMS = 20
CURVES = 1200
FRAMES = 24


@pytest.fixture(scope="module")
def client():
    client, cluster = start_cluster(2, device="cpu")
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope="module")
def grooms(tmp_path_factory):
    folder = tmp_path_factory.mktemp("grooms")
    for i in range(GROOMS):
        wc.write_npz(folder / f"groom_{i:02d}.npz", wc.synthetic.make_groom("head_hair", CURVES, seed=i).groom)
    return folder


def sha256(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def manifest_lines(folder):
    with open(os.path.join(folder, MANIFEST_NAME)) as f:
        return [json.loads(line) for line in f]


def hidden_files(folder):
    return [n for n in os.listdir(folder) if n.startswith(".")]


def primvars(path, prim, *names, time=None):
    """Primvars as written (the reader leaves result primvars out when it reads a groom back)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    api = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(prim))
    code = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    return {n: np.asarray(api.GetPrimvar(n).Get(code)) for n in names}


def test_batch_of_twenty_then_resume_after_a_deleted_output(client, grooms, tmp_path):
    out = tmp_path / "out"
    summary = run_batch([str(grooms / "*.npz")], out, client=client)
    assert summary.exit_code == 0 and summary.count("ok") == GROOMS and summary.workers == 2
    outputs = sorted(glob.glob(str(out / "*.usd")))
    assert [os.path.basename(p) for p in outputs] == [f"groom_{i:02d}.usd" for i in range(GROOMS)]
    assert hidden_files(out) == []
    lines = manifest_lines(out)
    assert len(lines) == GROOMS
    for entry in lines:
        assert entry["status"] == "ok" and entry["attempts"] == 1
        assert (entry["input_size"] == os.path.getsize(entry["input"])
                and entry["input_sha256"] == sha256(entry["input"]))
        assert entry["output_sha256"] == sha256(entry["output"])
        assert entry["settings"]["parameters"] == dataclasses.asdict(wc.ClumpParams())
    # the batch's results are what a direct call gives, item for item (checked on three of them)
    for i in (0, 7, 19):
        groom = wc.read_groom(grooms / f"groom_{i:02d}.npz")
        direct = wc.extract_clumps(groom)
        written = primvars(out / f"groom_{i:02d}.usd", "/groom/curves", "clumpid", "guideid")
        entry = next(e for e in lines if e["input"].endswith(f"groom_{i:02d}.npz"))
        assert entry["clump_count"] == direct.clump_count and entry["curves"] == CURVES
        np.testing.assert_array_equal(written["clumpid"], direct.clumpid)
        np.testing.assert_array_equal(written["guideid"], direct.guideid)

    before = {p: sha256(p) for p in outputs}
    os.remove(out / "groom_05.usd")
    with open(out / "groom_11.usd", "r+b") as f:  # a damaged output does not match its entry either
        f.truncate(100)
    resumed = run_batch([str(grooms / "*.npz")], out, client=client, resume=True)
    assert resumed.exit_code == 0
    assert resumed.count("skipped") == GROOMS - 2 and resumed.count("ok") == 2
    ran = sorted(os.path.basename(e["output"]) for e in resumed.entries if e["status"] == "ok")
    assert ran == ["groom_05.usd", "groom_11.usd"]
    assert {p: sha256(p) for p in outputs} == before  # remade bit for bit
    assert len(manifest_lines(out)) == GROOMS + 2

    # other parameters: nothing matches, everything runs again
    changed = run_batch([str(grooms / "groom_0[0-2].npz")], out, client=client, resume=True,
                        params=wc.ClumpParams(threshold=0.04))
    assert changed.count("ok") == 3 and changed.count("skipped") == 0


def test_a_corrupt_item_is_reported_while_the_rest_land(client, grooms, tmp_path, capsys):
    source = tmp_path / "in"
    source.mkdir()
    for i in range(4):
        shutil.copy(grooms / f"groom_{i:02d}.npz", source)
    (source / "broken.npz").write_bytes(b"PK\x03\x04 not really a zip archive")
    (source / "bad_header.hair").write_bytes(b"HAIR" + b"\xff" * 20)
    out = tmp_path / "out"
    summary = run_batch([str(source / "*.npz"), str(source / "*.hair")], out, client=client)
    assert summary.exit_code == 1
    assert summary.count("ok") == 4 and summary.count("failed") == 2
    for entry in summary.failed:
        assert os.path.basename(entry["input"]) in entry["error"] and "\n" not in entry["error"]
        assert entry["input_sha256"] == sha256(entry["input"])
        assert not os.path.exists(entry["output"])
    assert sorted(os.listdir(out)) == sorted([f"groom_{i:02d}.usd" for i in range(4)] + [MANIFEST_NAME])

    # the command line: one line per item, a summary, exit status 1, through an existing scheduler
    from warp_clumps.cli import main

    address = client.scheduler.address
    capsys.readouterr()
    code = main(["batch", str(source / "*.npz"), str(source / "*.hair"), "-o", str(tmp_path / "cli"),
                 "--scheduler", address, "--format", "npz"])
    assert code == 1
    err = capsys.readouterr().err
    assert "[6/6]" in err and "6 items: 4 ok, 2 failed, 0 skipped" in err
    assert "failed: " + str(source / "bad_header.hair") in err
    # one line an item: the path once
    assert f"{source / 'bad_header.hair'}: {source / 'bad_header.hair'}" not in err
    assert len(glob.glob(str(tmp_path / "cli" / "groom_*.npz"))) == 4


def test_a_refused_item_comes_back_as_a_result_not_a_failed_task(tmp_path):
    """A groom the library refuses is an ordinary outcome of a batch: the task returns its one
    line (Dask would log a raised error with its traceback from the worker, past ``-q``)."""
    from warp_clumps import batch

    bad = tmp_path / "bad_header.hair"
    bad.write_bytes(b"HAIR" + b"\xff" * 20)
    item = collect_items([str(bad)], tmp_path / "out")[0]
    outcome = batch._task_item(item, "cpu")
    assert outcome["kind"] == "refused" and outcome["error"].startswith(f"{bad}: byte ")
    assert "\n" not in outcome["error"] and not (tmp_path / "out").exists()


class DieWhileCommitting(distributed.WorkerPlugin):
    """Kills the worker process (os._exit, as a crash would) after an item's output is written to its
    temporary file and before it is renamed: once for ``once`` (a marker file remembers), always for
    ``always``."""

    def __init__(self, once, always, marker):
        self.once, self.always, self.marker = once, always, marker

    def setup(self, worker):
        from warp_clumps import batch

        original = batch._commit_output

        def commit(temp, output):
            name = os.path.basename(output)
            if name == self.always or (name == self.once and not os.path.exists(self.marker)):
                if name == self.once:
                    open(self.marker, "w").close()
                assert os.path.exists(temp)
                os._exit(1)
            original(temp, output)

        batch._commit_output = commit


def test_a_worker_killed_mid_item_leaves_nothing_partial(grooms, tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    out = tmp_path / "out"
    client, cluster = start_cluster(2, device="cpu")
    try:
        client.register_plugin(DieWhileCommitting("groom_02.usd", "groom_04.usd", str(tmp_path / "died")))
        summary = run_batch([str(grooms / "groom_0[0-7].npz")], out, client=client)
    finally:
        client.close()
        cluster.close()
    assert os.path.exists(tmp_path / "died")
    by_name = {os.path.basename(e["output"]): e for e in summary.entries}
    assert by_name["groom_02.usd"]["status"] == "ok" and by_name["groom_02.usd"]["attempts"] == 2
    assert by_name["groom_04.usd"]["status"] == "failed" and by_name["groom_04.usd"]["attempts"] == 2
    assert "worker died" in by_name["groom_04.usd"]["error"]
    assert summary.count("ok") == 7 and summary.exit_code == 1
    # nothing at the dead item's output, no temporary file left, every other output whole
    assert not os.path.exists(out / "groom_04.usd")
    assert hidden_files(out) == []
    for name, entry in by_name.items():
        if entry["status"] == "ok":
            assert sha256(out / name) == entry["output_sha256"]


def test_stale_temporaries_of_an_interrupted_run_are_removed(client, grooms, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    stale = [out / ".groom_00.usd.wcbatch-0123456789ab.usd", out / "..groom_00.usd.wcbatch-0123456789ab.77.partial.usd"]
    keep = [out / ".groom_00.usd.other", out / "notes.txt"]
    for p in stale + keep:
        p.write_text("x")
    summary = run_batch([str(grooms / "groom_00.npz")], out, client=client)
    assert summary.exit_code == 0
    assert not any(p.exists() for p in stale) and all(p.exists() for p in keep)


def test_one_worker_per_gpu_sees_only_its_card():
    import dask

    from warp_clumps.batch import per_gpu_cluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = per_gpu_cluster(2)
    client = distributed.Client(cluster)
    try:
        seen = client.run(lambda: os.environ.get("CUDA_VISIBLE_DEVICES"))
    finally:
        client.close()
        cluster.close()
    assert sorted(seen.values()) == ["0", "1"]


def test_bad_inputs_are_refused_before_anything_runs(grooms, tmp_path):
    with pytest.raises(wc.GroomError, match="matches no file"):
        collect_items([str(tmp_path / "*.usd")], tmp_path / "out")
    manifest = tmp_path / "items.jsonl"
    manifest.write_text(json.dumps({"input": str(grooms / "groom_00.npz"), "parameters": {"threshold": 0.05}}) + "\n"
                        + json.dumps({"input": str(grooms / "groom_01.npz"), "parameters": {"threshold": -1}}) + "\n")
    with pytest.raises(wc.GroomError, match="items.jsonl line 2: parameter threshold"):
        collect_items([str(manifest)], tmp_path / "out")
    manifest.write_text(json.dumps({"input": str(grooms / "groom_00.npz"), "parameters": {"treshold": 0.05}}) + "\n")
    with pytest.raises(wc.GroomError, match="line 1: unknown parameter 'treshold'"):
        collect_items([str(manifest)], tmp_path / "out")
    manifest.write_text(json.dumps({"input": str(grooms / "groom_00.npz"), "output": "a.usd"}) + "\n"
                        + json.dumps({"input": str(grooms / "groom_01.npz"), "output": "a.usd"}) + "\n")
    with pytest.raises(wc.GroomError, match="would both be written"):
        collect_items([str(manifest)], tmp_path / "out")
    for outside in ("../a.usd", "sub/../../a.usd", str(tmp_path / "elsewhere.usd")):
        manifest.write_text(json.dumps({"input": str(grooms / "groom_00.npz"), "output": outside}) + "\n")
        with pytest.raises(wc.GroomError, match="line 1: 'output' .* lies outside the output folder"):
            collect_items([str(manifest)], tmp_path / "out")
    manifest.write_text(json.dumps({"input": str(grooms / "groom_00.npz"), "output": "sub/../a.usd"}) + "\n")
    assert collect_items([str(manifest)], tmp_path / "out")[0].output == str(tmp_path / "out" / "a.usd")
    manifest.write_text("{not json\n")
    with pytest.raises(wc.GroomError, match="line 1: not JSON"):
        collect_items([str(manifest)], tmp_path / "out")
    from warp_clumps.cli import main

    assert main(["batch", str(manifest), "-o", str(tmp_path / "out"), "-q"]) == 2  # before any cluster starts
    # an output folder that is a file, or under one, is refused as the batch's start (it was an
    # "internal error", exit 1)
    (tmp_path / "a_file").write_text("")
    for folder in (tmp_path / "a_file", tmp_path / "a_file" / "sub"):
        assert main(["batch", str(grooms / "groom_00.npz"), "-o", str(folder), "-q"]) == 2
    assert not (tmp_path / "out").exists()
    manifest.write_text(json.dumps({"input": "groom_03.npz", "output": "sub/three.usda",
                                    "parameters": {"mode": "generate"}, "rest_frame": 4}) + "\n")
    shutil.copy(grooms / "groom_03.npz", tmp_path)
    (item,) = collect_items([str(manifest)], tmp_path / "out", params=wc.ClumpParams(threshold=0.04))
    assert item.input == str(tmp_path / "groom_03.npz") and item.output == str(tmp_path / "out" / "sub" / "three.usda")
    assert item.parameters["mode"] == "generate" and item.parameters["threshold"] == 0.04 and item.rest_frame == 4.0


# ---------------------------------------------------------------- animated grooms


def rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def frame_points(groom, frame):
    """Frames 1-12 move the groom rigidly (a turn about z and a slide); frames 13-24 bend every curve
    about its root, more towards the tip, from the frame-12 pose."""
    points = groom.points.astype(np.float64)
    rigid = min(frame, 12)
    moved = points @ rotation_z(0.04 * (rigid - 1)).T + np.array([0.3 * (rigid - 1), 0.1 * (rigid - 1), 0.0])
    if frame <= 12:
        return moved
    roots = np.repeat(moved[groom.curve_offsets[:-1]], groom.curve_vertex_counts, axis=0)
    first = np.repeat(groom.curve_offsets[:-1], groom.curve_vertex_counts)
    along = (np.arange(groom.point_count) - first) / np.repeat(np.maximum(groom.curve_vertex_counts - 1, 1),
                                                                groom.curve_vertex_counts)
    angle = 0.03 * (frame - 12) * along
    rel = moved - roots
    c, s = np.cos(angle), np.sin(angle)
    bent = np.stack([rel[:, 0], c * rel[:, 1] - s * rel[:, 2], s * rel[:, 1] + c * rel[:, 2]], axis=1)
    return roots + bent


def write_animated(path, groom, frames=FRAMES, counts_at=None):
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    root = UsdGeom.Xform.Define(stage, "/groom")
    stage.SetDefaultPrim(root.GetPrim())
    curves = UsdGeom.BasisCurves.Define(stage, "/groom/hair")
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(groom.curve_vertex_counts))
    if counts_at is not None:  # a frame whose vertex counts differ: curves 0 and 1 trade a vertex
        bad = groom.curve_vertex_counts.copy()
        bad[0] += 1
        bad[1] -= 1
        curves.GetCurveVertexCountsAttr().Set(Vt.IntArray.FromNumpy(groom.curve_vertex_counts), 1)
        curves.GetCurveVertexCountsAttr().Set(Vt.IntArray.FromNumpy(bad), counts_at)
        curves.GetCurveVertexCountsAttr().Set(Vt.IntArray.FromNumpy(groom.curve_vertex_counts), counts_at + 1)
    attr = curves.CreatePointsAttr()
    for f in range(1, frames + 1):
        attr.Set(Vt.Vec3fArray.FromNumpy(frame_points(groom, f).astype(np.float32)), f)
    stage.GetRootLayer().Save()


@pytest.fixture(scope="module")
def animated_groom(tmp_path_factory):
    groom = wc.synthetic.make_groom("head_hair", CURVES, seed=3).groom
    path = tmp_path_factory.mktemp("animated") / "walk.usdc"
    write_animated(path, groom)
    return groom, path


def guides_at(path, time):
    return wc.read_groom(path, prim="/groom/guides", time=time)


@pytest.mark.parametrize("mode", ["select", "generate"])
def test_animated_groom_on_the_cluster(client, animated_groom, tmp_path, mode):
    groom, path = animated_groom
    summary = run_batch([str(path)], tmp_path, client=client, params=wc.ClumpParams(mode=mode), frames_per_task=5)
    (entry,) = summary.entries
    assert entry["status"] == "ok" and entry["frames"] == FRAMES and entry["rest_frame"] == 1.0
    out = tmp_path / "walk.usd"
    assert entry["output_sha256"] == sha256(out) and hidden_files(tmp_path) == []

    # clumps decided on the rest frame: what a direct call on frame 1 gives, on every frame
    rest = wc.extract_clumps(wc.Groom(frame_points(groom, 1), groom.curve_vertex_counts), mode=mode)
    assert entry["clump_count"] == rest.clump_count
    for t in (1, 9, 24):
        curves = wc.read_groom(out, prim="/groom/hair", time=t)
        written = primvars(out, "/groom/hair", "clumpid", "guideid", time=t)
        np.testing.assert_array_equal(written["clumpid"], rest.clumpid)
        np.testing.assert_array_equal(written["guideid"], rest.guideid)
        np.testing.assert_allclose(curves.points, frame_points(groom, t), atol=1e-4)

    g1 = guides_at(out, 1)
    assert g1.curve_count == rest.clump_count
    np.testing.assert_array_equal(g1.points, rest.guides.points)
    np.testing.assert_array_equal(g1.point_attributes["clumpwidth"], rest.clump_width)
    np.testing.assert_array_equal(g1.curve_attributes["clumpradius"], rest.clump_radius)
    scale = float(np.ptp(groom.points, axis=0).max())
    # a rigidly moved frame gives the rigidly moved guides, widths and radii
    g9 = guides_at(out, 9)
    moved = g1.points.astype(np.float64) @ rotation_z(0.04 * 8).T + np.array([2.4, 0.8, 0.0])
    np.testing.assert_allclose(g9.points, moved, atol=1e-5 * scale)
    np.testing.assert_allclose(g9.point_attributes["clumpwidth"], g1.point_attributes["clumpwidth"], atol=1e-5 * scale)
    np.testing.assert_allclose(g9.curve_attributes["clumpradius"], g1.curve_attributes["clumpradius"],
                               atol=1e-5 * scale)
    # a bent frame: the guides follow their members
    g24 = guides_at(out, 24)
    bent = frame_points(groom, 24)
    if mode == "select":
        chosen = groom.subset(rest.guideid[np.unique(rest.clumpid, return_index=True)[1]])
        source = wc.Groom(bent, groom.curve_vertex_counts).subset(
            rest.guideid[np.unique(rest.clumpid, return_index=True)[1]])
        assert chosen.curve_count == g24.curve_count
        np.testing.assert_allclose(g24.points, source.points, atol=1e-5 * scale)
    else:
        # what a direct call gives on that frame with the rest frame's clumps as external ids
        direct = wc.extract_clumps(wc.Groom(bent, groom.curve_vertex_counts), mode=mode, clump_ids=rest.clumpid)
        np.testing.assert_array_equal(g24.points, direct.guides.points)
        np.testing.assert_array_equal(g24.point_attributes["clumpwidth"], direct.clump_width)
        np.testing.assert_array_equal(g24.curve_attributes["clumpradius"], direct.clump_radius)
        guide_clump = np.repeat(np.arange(rest.clump_count), g24.curve_vertex_counts)
        g12 = guides_at(out, 12)
        assert np.abs(g24.points[guide_clump == 0] - g12.points[guide_clump == 0]).max() > 1e-3 * scale


def test_an_animated_groom_as_one_file_per_frame(client, animated_groom, tmp_path):
    from pxr import Usd, UsdGeom, Vt

    groom, _ = animated_groom
    frames = tmp_path / "cache"
    frames.mkdir()
    for f in range(1, 7):  # one static file per frame, named with its number
        stage = Usd.Stage.CreateNew(str(frames / f"walk.{f:04d}.usdc"))
        root = UsdGeom.Xform.Define(stage, "/groom")
        stage.SetDefaultPrim(root.GetPrim())
        curves = UsdGeom.BasisCurves.Define(stage, "/groom/hair")
        curves.CreateTypeAttr(UsdGeom.Tokens.linear)
        curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(groom.curve_vertex_counts))
        curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(frame_points(groom, f + 10).astype(np.float32)))
        stage.GetRootLayer().Save()
    manifest = tmp_path / "items.jsonl"
    manifest.write_text(json.dumps({"frames": "cache/walk.*.usdc", "rest_frame": 3,
                                    "parameters": {"mode": "generate"}}) + "\n")
    out = tmp_path / "out"
    summary = run_batch([str(manifest)], out, client=client, frames_per_task=4)
    (entry,) = summary.entries
    assert entry["status"] == "ok" and entry["frames"] == 6 and entry["rest_frame"] == 3.0, entry
    assert entry["output"] == str(out / "walk.usd")
    # the same frames as time samples of one file, in this process, give the same guides
    sampled = tmp_path / "sampled.usdc"
    stage = Usd.Stage.CreateNew(str(sampled))
    curves = UsdGeom.BasisCurves.Define(stage, "/groom/hair")
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(groom.curve_vertex_counts))
    for f in range(1, 7):
        curves.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(frame_points(groom, f + 10).astype(np.float32)), f)
    stage.GetRootLayer().Save()
    decision, guides = animated.extract_animated(sampled, params=wc.ClumpParams(mode="generate"), rest_frame=3)
    assert entry["clump_count"] == decision.result.clump_count
    for frame in guides:
        written = guides_at(out / "walk.usd", frame.time)
        np.testing.assert_array_equal(written.points, frame.points)
        np.testing.assert_array_equal(written.curve_attributes["clumpradius"], frame.clump_radius)
    # resume: the frame files are the input; touching one of them runs the item again
    assert run_batch([str(manifest)], out, client=client, resume=True).count("skipped") == 1
    curves_file = frames / "walk.0002.usdc"
    stage = Usd.Stage.Open(str(curves_file))
    UsdGeom.BasisCurves(stage.GetPrimAtPath("/groom/hair")).GetPointsAttr().Set(
        Vt.Vec3fArray.FromNumpy(frame_points(groom, 20).astype(np.float32)))
    stage.GetRootLayer().Save()
    assert run_batch([str(manifest)], out, client=client, resume=True).count("ok") == 1


def test_a_frame_with_other_vertex_counts_is_named(animated_groom, tmp_path):
    groom, _ = animated_groom
    path = tmp_path / "broken.usda"
    write_animated(path, groom, frames=10, counts_at=7)
    assert animated.time_codes(path) == [float(f) for f in range(1, 11)]
    decision = animated.decide_on_rest(path, rest_frame=2)
    assert decision.rest_time == 2.0 and decision.times[0] == 1.0
    frames = animated.read_frames(decision, [3, 6])
    np.testing.assert_allclose(frames[1][1], frame_points(groom, 6), atol=1e-4)
    with pytest.raises(wc.GroomFileError, match=r"frame 7: prim /groom/hair curve 0 has \d+ vertices; "
                                                r"at the rest frame 2 it has"):
        animated.read_frames(decision, [6, 7, 8])
    with pytest.raises(wc.GroomError, match="outside the groom's time codes"):
        animated.decide_on_rest(path, rest_frame=40)


def test_animated_output_keeps_write_usds_promises(animated_groom, tmp_path):
    """extract_animated's output: the guides prim tagged (a later read gives the hair alone), not
    nested under a gprim, the stage's units and default prim added; its input never replaced, and
    a bad output refused before any frame is computed."""
    from pxr import Usd, UsdGeom, Vt

    groom, _ = animated_groom
    path = tmp_path / "bare.usda"  # no default prim, no up axis or units, the curves at the root
    stage = Usd.Stage.CreateNew(str(path))
    curves = UsdGeom.BasisCurves.Define(stage, "/hair")
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(groom.curve_vertex_counts))
    for f in range(1, 4):
        curves.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(frame_points(groom, f).astype(np.float32)), f)
    stage.GetRootLayer().Save()
    before = sha256(path)
    with pytest.raises(wc.GroomFileError, match="never replaced"):
        animated.extract_animated(path, path)
    assert sha256(path) == before
    calls = []
    with pytest.raises(wc.GroomFileError, match=r"must end in \.usd"):
        animated.extract_animated(path, tmp_path / "out.txt", progress=lambda *a: calls.append(a))
    assert calls == []
    out = tmp_path / "out.usda"
    decision, _ = animated.extract_animated(path, out)
    written = Usd.Stage.Open(str(out))
    assert written.GetDefaultPrim().GetPath() == "/hair"
    assert written.HasAuthoredMetadata("upAxis") and written.HasAuthoredMetadata("metersPerUnit")
    assert written.GetPrimAtPath("/guides").IsA(UsdGeom.BasisCurves)
    assert not written.GetPrimAtPath("/hair/guides")
    assert wc.read_groom(out, time=2).curve_count == groom.curve_count
    assert wc.read_groom(out, prim="/guides", time=2).curve_count == decision.result.clump_count
    del written
    # the output read again is the same groom: running on it again gives the same clumps
    again, _ = animated.extract_animated(out, tmp_path / "again.usda")
    np.testing.assert_array_equal(again.result.clumpid, decision.result.clumpid)


def test_a_refused_frame_in_a_batch_is_one_line(client, animated_groom, tmp_path):
    """A frame the library refuses (a curve count that changes at frame 3) fails its item with one
    line; its task returns the line (a raised error would be logged by the worker with its
    traceback, past ``-q``), and the write task passes it on."""
    from pxr import Usd, UsdGeom, Vt

    from warp_clumps import batch

    groom, _ = animated_groom
    path = tmp_path / "topo.usda"
    stage = Usd.Stage.CreateNew(str(path))
    curves = UsdGeom.BasisCurves.Define(stage, "/hair")
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    small = groom.subset(np.arange(groom.curve_count - 1))
    for f in range(1, 5):
        g = small if f == 3 else groom
        points = frame_points(groom, f)[: g.point_count].astype(np.float32)
        curves.GetCurveVertexCountsAttr().Set(Vt.IntArray.FromNumpy(g.curve_vertex_counts), f)
        curves.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points), f)
    stage.GetRootLayer().Save()
    summary = run_batch([str(path)], tmp_path / "out", client=client, frames_per_task=2)
    (entry,) = summary.entries
    assert entry["status"] == "failed" and "\n" not in entry["error"] and "frame 3" in entry["error"], entry
    assert not (tmp_path / "out" / "topo.usd").exists()
    rest = {"decision": animated.decide_on_rest(path)}
    outcome = batch._task_frames(rest, [3.0], "cpu")
    assert outcome["kind"] == "refused" and "frame 3" in outcome["error"] and "\n" not in outcome["error"]
    item = collect_items([str(path)], tmp_path / "out")[0]
    assert batch._task_write_animated(item, rest, batch._task_frames(rest, [1.0], "cpu"), outcome) == outcome


def test_frame_numbers_in_file_names(tmp_path, caplog):
    assert [animated.frame_number(n) for n in ("walk.1001.usd", "walk.0007.usdc", "walk.1001.5.usd", "walk.-5.usd",
                                               "walk_v2.1001.usd", "walk_1001.usd", "walk.usd")] == \
        [1001.0, 7.0, 1001.5, -5.0, 1001.0, 1001.0, None]
    for f in (1001, 1002, 1004, 1005):
        (tmp_path / f"walk.{f}.usd").write_text("#usda 1.0\n")
    names = [str(tmp_path / f"walk.{f}.usd") for f in (1001, 1002, 1004, 1005)]
    with caplog.at_level(logging.WARNING, logger="warp_clumps.animated"):
        assert list(animated.frame_file_times(names)) == [1001.0, 1002.0, 1004.0, 1005.0]
    assert sum("skip frames (1002 to 1004" in r.getMessage() for r in caplog.records) == 1
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="warp_clumps.animated"):
        animated.frame_file_times(names, warn=False)  # the batch's ordering: the item warns once
    assert not any("skip frames" in r.getMessage() for r in caplog.records)
    with pytest.raises(wc.GroomFileError, match=r"walk\.1003\.usd: no such file"):
        animated.frame_file_times([*names, str(tmp_path / "walk.1003.usd")])


def test_a_prim_that_is_not_curves_is_named(animated_groom):
    _, path = animated_groom
    with pytest.raises(wc.GroomFileError, match="/groom is a prim of type Xform, not a BasisCurves prim"):
        animated.extract_animated(path, prim="/groom")
    with pytest.raises(wc.GroomFileError, match="/nothing is no prim, not a BasisCurves prim"):
        animated.time_codes(path, prim="/nothing")


def test_item_warnings_go_into_the_manifest_named_by_input(client, grooms, tmp_path, caplog):
    """A guide budget finer than the groom allows warns; the batch records the warning in the item's
    manifest entry and logs it with the item's input (workers log none of their own)."""
    out = tmp_path / "out"
    params = wc.ClumpParams(curves_per_guide=6)
    with caplog.at_level(logging.WARNING, logger="warp_clumps.batch"):
        summary = run_batch([str(grooms / "groom_00.npz")], out, client=client, params=params)
    assert summary.exit_code == 0
    (entry,) = manifest_lines(out)
    assert any("clumps are small" in w for w in entry["warnings"])
    assert any(record.getMessage().startswith(str(grooms / "groom_00.npz"))
               and "clumps are small" in record.getMessage() for record in caplog.records)


def test_a_batch_never_writes_over_a_layer_of_its_input(tmp_path):
    """A manifest whose output is a sublayer of its input (in the output folder): the item fails
    with one line and the layer is untouched."""
    from pxr import Usd, UsdGeom, Vt

    groom = wc.synthetic.head_hair(200, seed=2).groom
    data = tmp_path / "data.usda"
    stage = Usd.Stage.CreateNew(str(data))
    curves = UsdGeom.BasisCurves.Define(stage, "/root/hair")
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(groom.curve_vertex_counts))
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(groom.points))
    stage.GetRootLayer().Save()
    top = Usd.Stage.CreateNew(str(tmp_path / "top.usda"))
    top.GetRootLayer().subLayerPaths.append("data.usda")
    top.GetRootLayer().Save()
    before = data.read_bytes()
    manifest = tmp_path / "items.jsonl"
    manifest.write_text(json.dumps({"input": "top.usda", "output": "data.usda"}) + "\n")
    from warp_clumps import batch

    item = collect_items([str(manifest)], tmp_path)[0]
    outcome = batch._task_item(item, "cpu")
    assert outcome["kind"] == "refused" and "is a layer of" in outcome["error"], outcome
    assert data.read_bytes() == before


def test_extract_on_an_animated_groom_says_which_frame_it_clumps(animated_groom, tmp_path):
    import subprocess

    _, path = animated_groom
    done = subprocess.run([sys.executable, "-m", "warp_clumps", "extract", str(path), "-o", str(tmp_path / "o.usda"),
                           "--time", "9"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert f"is animated ({FRAMES} time samples, 1 to {FRAMES}): clumping time 9 only; 'warp-clumps batch'" \
        in done.stderr, done.stderr
