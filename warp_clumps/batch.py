"""Many grooms, and every frame of animated grooms, on Dask distributed.

:func:`run_batch` sends one task per groom (and, for an animated USD groom, a
rest-frame task, then the frames in chunks, then a write task) to a Dask
cluster: an embedded ``LocalCluster`` of worker processes by default, or an
existing scheduler. Every output is written beside its target under a
temporary name and renamed over it; a JSON-lines manifest in the output folder
records each item (input size and hash, parameters, status, clump count,
times, the output's size and hash, or the one-line error of a failed item).
A failed item does not stop the others. A worker that dies mid-item leaves
nothing at that item's output; the item is tried once more, then reported.

Dask is an optional extra: ``pip install "warp-clumps[batch]"``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import hashlib
import json
import logging
import os
import re
import socket
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .errors import GroomError, GroomFileError
from .params import ClumpParams

__all__ = [
    "MANIFEST_NAME",
    "BatchItem",
    "BatchSummary",
    "collect_items",
    "file_digest",
    "per_gpu_cluster",
    "read_manifest",
    "remove_stale_temporaries",
    "remove_temporaries",
    "run_batch",
    "start_cluster",
]

_log = logging.getLogger(__name__)

#: File name of the manifest written in the output folder (JSON lines, one entry per finished item).
MANIFEST_NAME = "warp_clumps_manifest.jsonl"
# marks the temporary files of an item's output (in the output folder, hidden)
_TEMP_TAG = ".wcbatch-"
_OUTPUT_FORMATS = ("usd", "usda", "usdc", "npz")
_MANIFEST_KEYS = {"input", "frames", "output", "parameters", "rest_frame", "prim", "clump_attribute"}
_GLOB_CHARS = set("*?[")
# Warp's log level for warnings and errors only (its module-load lines are info)
_WARP_QUIET_LOG_LEVEL = 30


@dataclass
class BatchItem:
    """One groom of a batch.

    Attributes:
        input: The groom file (absolute path).
        output: Where its result goes (absolute path, ``.usd``/``.usda``/``.usdc`` or ``.npz``).
        parameters: The item's full parameters, as ``ClumpParams`` fields.
        rest_frame: Animated USD: the time code clumps are decided on (default the first).
        prim: USD: read only the BasisCurves prim at this path.
        clump_attribute: Use this curve attribute as external clump ids instead of clustering.
        frames: An animated groom as one USD file per frame (absolute paths, each named with its
            frame number); ``input`` is then the first of them.
    """

    input: str
    output: str
    parameters: dict[str, Any]
    rest_frame: float | None = None
    prim: str | None = None
    clump_attribute: str | None = None
    frames: list[str] | None = None

    def settings(self) -> dict[str, Any]:
        """Everything that decides the item's output, as recorded in the manifest."""
        out = {"parameters": self.parameters, "rest_frame": self.rest_frame, "prim": self.prim,
               "clump_attribute": self.clump_attribute}
        if self.frames is not None:
            out["frames"] = self.frames
        return out

    def input_digest(self) -> tuple[int, str]:
        """Size and SHA-256 of the input; for per-frame files, their total size and the SHA-256 of
        their names and hashes."""
        if self.frames is None:
            return file_digest(self.input)
        total, h = 0, hashlib.sha256()
        for path in self.frames:
            size, digest = file_digest(path)
            total += size
            h.update(f"{os.path.basename(path)} {digest}\n".encode())
        return total, h.hexdigest()

    def inputs_exist(self) -> bool:
        """Whether every input file is there."""
        return all(os.path.isfile(p) for p in (self.frames or [self.input]))


@dataclass
class BatchSummary:
    """What a batch did.

    Attributes:
        entries: One manifest entry per item, in input order (``status`` is
            ``"ok"``, ``"failed"`` or ``"skipped"``).
        seconds: Wall-clock time of the whole batch.
        manifest: Path of the manifest.
        workers: Workers of the cluster when the batch started.
    """

    entries: list[dict[str, Any]]
    seconds: float
    manifest: str
    workers: int = 0

    def count(self, status: str) -> int:
        """Items with this status."""
        return sum(1 for e in self.entries if e["status"] == status)

    @property
    def failed(self) -> list[dict[str, Any]]:
        """Entries of the items that failed."""
        return [e for e in self.entries if e["status"] == "failed"]

    @property
    def exit_code(self) -> int:
        """0 when no item failed, else 1."""
        return 1 if self.failed else 0

    def describe(self) -> str:
        """One line: counts, time, curves and frames per second."""
        done = [e for e in self.entries if e["status"] == "ok"]
        curves = sum(e.get("curves", 0) for e in done)
        frames = sum(e.get("frames", 0) for e in done)
        rate = f", {len(done) / self.seconds:.2f} items/s" if self.seconds > 0 and done else ""
        extra = f", {frames} frames" if frames else ""
        return (f"{len(self.entries)} items: {self.count('ok')} ok, {self.count('failed')} failed, "
                f"{self.count('skipped')} skipped; {curves} curves{extra} in {self.seconds:.1f}s on "
                f"{self.workers} workers{rate}; manifest {self.manifest}")


# ---------------------------------------------------------------- inputs


def _full_parameters(base: ClumpParams, overrides: dict[str, Any], where: str) -> dict[str, Any]:
    if not isinstance(overrides, dict):
        raise GroomError(f"{where}: 'parameters' must be an object of ClumpParams fields")
    names = {f.name for f in dataclasses.fields(ClumpParams)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise GroomError(f"{where}: unknown parameter '{unknown[0]}'; expected some of {', '.join(sorted(names))}")
    try:
        return dataclasses.asdict(base.replace(**overrides))
    except GroomError as exc:
        raise GroomError(f"{where}: {exc}") from None


def _read_item_manifest(path: str, output_dir: str, output_format: str, base: ClumpParams) -> list[BatchItem]:
    items = []
    folder = os.path.dirname(os.path.abspath(path))
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise GroomFileError(f"{path}: cannot read the batch manifest: {exc}") from None
    for number, line in enumerate(lines, 1):
        where = f"{path} line {number}"
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise GroomFileError(f"{where}: not JSON: {exc.msg} at column {exc.colno}") from None
        if not isinstance(record, dict) or not (isinstance(record.get("input"), str) or "frames" in record):
            raise GroomFileError(f"{where}: expected an object with an 'input' path (or 'frames')")
        unknown = sorted(set(record) - _MANIFEST_KEYS)
        if unknown:
            raise GroomFileError(f"{where}: unknown key '{unknown[0]}'; "
                                 f"expected some of {', '.join(sorted(_MANIFEST_KEYS))}")
        frames = None
        if "frames" in record:
            frames = _frame_files(record["frames"], folder, where)
            source = frames[0]
        else:
            source = os.path.join(folder, record["input"])
        output = record.get("output")
        if output is None:
            output = _default_output(source, output_dir, "usd" if frames else output_format, strip_frame=bool(frames))
        elif not isinstance(output, str) or not output.lower().endswith(tuple("." + x for x in _OUTPUT_FORMATS)):
            raise GroomFileError(f"{where}: 'output' must be a path ending in .usd, .usda, .usdc or .npz")
        elif not _inside(output_dir, os.path.join(output_dir, output)):
            # a manifest made elsewhere must not write where the user did not point -o
            raise GroomFileError(f"{where}: 'output' {output!r} lies outside the output folder {output_dir}; "
                                 f"give a path relative to it, without '..'")
        rest = record.get("rest_frame")
        if rest is not None and (isinstance(rest, bool) or not isinstance(rest, (int, float))):
            raise GroomFileError(f"{where}: 'rest_frame' must be a number")
        for key in ("prim", "clump_attribute"):
            if record.get(key) is not None and not isinstance(record[key], str):
                raise GroomFileError(f"{where}: '{key}' must be a string")
        items.append(BatchItem(os.path.abspath(source), os.path.abspath(os.path.join(output_dir, output)),
                               _full_parameters(base, record.get("parameters") or {}, where),
                               None if rest is None else float(rest), record.get("prim"), record.get("clump_attribute"),
                               frames))
    return items


def _frame_files(value: Any, folder: str, where: str) -> list[str]:
    """Per-frame files of a manifest line: a glob pattern or a list of paths, relative to the manifest."""
    if isinstance(value, str):
        paths = sorted(p for p in glob.glob(os.path.join(folder, value)) if os.path.isfile(p))
        if not paths:
            raise GroomFileError(f"{where}: 'frames' pattern {value} matches no file")
    elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
        paths = [os.path.join(folder, v) for v in value]
        missing = [p for p in paths if not os.path.isfile(p)]
        if missing:
            raise GroomFileError(f"{where}: frame file {missing[0]}: no such file")
    else:
        raise GroomFileError(f"{where}: 'frames' must be a glob pattern or a list of paths")
    if not all(p.lower().endswith((".usd", ".usda", ".usdc")) for p in paths):
        raise GroomFileError(f"{where}: per-frame files must be USD")
    from .animated import frame_file_times

    try:
        # (the item's own reading warns of skipped frames, into its manifest entry: not twice)
        ordered = list(frame_file_times(paths, warn=False).values())
    except GroomError as exc:
        raise GroomFileError(f"{where}: {exc}") from None
    return [os.path.abspath(p) for p in ordered]


def _inside(folder: str, path: str) -> bool:
    """Whether ``path`` lies inside ``folder`` (both made absolute and normalised; links are not followed)."""
    folder, path = os.path.abspath(folder), os.path.abspath(path)
    return os.path.commonpath([folder, path]) == folder and path != folder


def _default_output(source: str, output_dir: str, output_format: str, strip_frame: bool = False) -> str:
    stem = os.path.splitext(os.path.basename(source))[0]
    if strip_frame:  # walk.1001.usd -> walk
        stem = re.sub(r"[._-]*\d+$", "", stem) or "frames"
    return os.path.join(output_dir, f"{stem}.{output_format}")


def collect_items(inputs: Iterable[str | os.PathLike], output_dir: str | os.PathLike, *,
                  params: ClumpParams | None = None, output_format: str = "usd", rest_frame: float | None = None,
                  prim: str | None = None, clump_attribute: str | None = None) -> list[BatchItem]:
    """The items of a batch from paths, globs and JSON-lines manifests.

    A ``.jsonl`` input is a manifest: one JSON object per line with ``input``
    (relative to the manifest's folder) and optionally ``output`` (relative to
    ``output_dir``), ``parameters`` (``ClumpParams`` fields over ``params``),
    ``rest_frame``, ``prim`` and ``clump_attribute``; ``frames`` (a glob
    pattern or a list of USD files named with their frame numbers) in place
    of ``input`` makes one animated groom of one file per frame, written by
    default to ``output_dir/NAME.usd`` (the first file's name less its
    number). Other inputs are files or
    glob patterns (``**`` recurses); each becomes ``output_dir/STEM.FORMAT``.

    Raises:
        GroomError: A pattern matches nothing, a file is missing, a manifest
            line is malformed or has a bad parameter (the line is named), two
            items would write the same output, or an output is its input.
    """
    if output_format not in _OUTPUT_FORMATS:
        raise GroomError(f"output format '{output_format}': expected one of {', '.join(_OUTPUT_FORMATS)}")
    base = params or ClumpParams()
    output_dir = os.path.abspath(os.fspath(output_dir))
    defaults = _full_parameters(base, {}, "parameters")
    items: list[BatchItem] = []
    for entry in inputs:
        entry = os.fspath(entry)
        if entry.lower().endswith(".jsonl") and os.path.isfile(entry):
            for item in _read_item_manifest(entry, output_dir, output_format, base):
                item.rest_frame = rest_frame if item.rest_frame is None else item.rest_frame
                item.prim = item.prim or prim
                item.clump_attribute = item.clump_attribute or clump_attribute
                items.append(item)
            continue
        if _GLOB_CHARS & set(entry):
            paths = sorted(p for p in glob.glob(entry, recursive=True) if os.path.isfile(p))
            if not paths:
                raise GroomError(f"{entry}: the pattern matches no file")
        elif os.path.isfile(entry):
            paths = [entry]
        else:
            raise GroomFileError(f"{entry}: no such file")
        for p in paths:
            items.append(BatchItem(os.path.abspath(p), _default_output(p, output_dir, output_format), dict(defaults),
                                   rest_frame, prim, clump_attribute))
    if not items:
        raise GroomError("the batch has no inputs")
    seen: dict[str, str] = {}
    for item in items:
        if item.output in seen:
            raise GroomError(f"{item.input} and {seen[item.output]} would both be written to {item.output}; "
                             f"give them distinct outputs in a manifest")
        if item.output == item.input:
            raise GroomError(f"{item.output}: the output would overwrite the input")
        seen[item.output] = item.input
    return items


# ---------------------------------------------------------------- files


def file_digest(path: str) -> tuple[int, str]:
    """Size in bytes and SHA-256 (hex) of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while True:
            block = f.read(1 << 20)
            if not block:
                break
            size += len(block)
            h.update(block)
    return size, h.hexdigest()


def _temp_output(output: str) -> str:
    directory, base = os.path.split(output)
    ext = os.path.splitext(base)[1]
    return os.path.join(directory, f".{base}{_TEMP_TAG}{uuid.uuid4().hex[:12]}{ext}")


def _is_temp_of(name: str, output: str) -> bool:
    """Whether ``name`` (in the output's folder) is one of the output's temporary files (ours, or
    the partial file a writer makes beside ours)."""
    base = os.path.basename(output)
    return name.startswith((f".{base}{_TEMP_TAG}", f"..{base}{_TEMP_TAG}"))


def remove_temporaries(output: str) -> int:
    """Delete what an interrupted write of ``output`` left in its folder; returns how many files."""
    directory = os.path.dirname(output)
    removed = 0
    try:
        names = os.listdir(directory)
    except OSError:
        return 0
    for name in names:
        if _is_temp_of(name, output):
            try:
                os.remove(os.path.join(directory, name))
                removed += 1
            except OSError:
                pass
    return removed


def remove_stale_temporaries(outputs: Iterable[str]) -> int:
    """Delete the temporary files that earlier, interrupted runs left for any of ``outputs`` (one
    listing per folder); returns how many files."""
    folders: dict[str, set[str]] = {}
    for output in outputs:
        folders.setdefault(os.path.dirname(output), set()).add(os.path.basename(output))
    removed = 0
    for folder, bases in folders.items():
        try:
            names = os.listdir(folder)
        except OSError:
            continue
        for name in names:
            if _TEMP_TAG in name and name.lstrip(".").split(_TEMP_TAG)[0] in bases and name.startswith("."):
                try:
                    os.remove(os.path.join(folder, name))
                    removed += 1
                except OSError:
                    pass
    return removed


def _commit_output(temp: str, output: str) -> None:
    """Move a finished temporary output over its target (atomic on one file system)."""
    os.replace(temp, output)


def read_manifest(path: str) -> dict[str, dict[str, Any]]:
    """The last entry per output of a JSON-lines batch manifest; lines that do not parse (a line cut
    short by a crash) are skipped."""
    entries: dict[str, dict[str, Any]] = {}
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(entry, dict) and isinstance(entry.get("output"), str):
                    entries[entry["output"]] = entry
    except FileNotFoundError:
        pass
    return entries


def _up_to_date(item: BatchItem, entry: dict[str, Any] | None) -> bool:
    """Whether a manifest entry says the item's output on disk is the one this item would make."""
    if entry is None or entry.get("status") != "ok" or entry.get("input") != item.input:
        return False
    if entry.get("settings") != item.settings() or not os.path.isfile(item.output) or not item.inputs_exist():
        return False
    if (entry.get("output_size"), entry.get("output_sha256")) != file_digest(item.output):
        return False
    return (entry.get("input_size"), entry.get("input_sha256")) == item.input_digest()


# ---------------------------------------------------------------- worker side


def _worker_device(device: str) -> str:
    """Start Warp quietly in a worker, hold usd-core to this worker's one thread, resolve ``auto``."""
    from pxr import Work

    from .quiet import start_warp

    # one core per worker: usd-core's own thread pool would otherwise take every core in each worker
    Work.SetConcurrencyLimit(1)
    wp = start_warp()  # Warp started without its banner and CUDA-driver warning
    wp.config.log_level = _WARP_QUIET_LOG_LEVEL
    if device == "auto":
        return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
    return device


def _where() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _params_of(item: BatchItem) -> ClumpParams:
    return ClumpParams(**item.parameters)


def _finish_output(write: Callable[[str], None], output: str) -> tuple[int, str]:
    """Write through a temporary file in the output's folder, hash it, then rename it over the output."""
    temp = _temp_output(output)
    try:
        write(temp)
        size, digest = file_digest(temp)
        _commit_output(temp, output)
    finally:
        if os.path.exists(temp):
            os.remove(temp)
    return size, digest


@contextlib.contextmanager
def _quiet_extract_warnings():
    """Within the block, extract_clumps logs no warnings (the batch reports them, with the item)."""
    extract_log = logging.getLogger("warp_clumps.extract")
    level = extract_log.level
    extract_log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        extract_log.setLevel(level)


def _task_item(item: BatchItem, device: str) -> dict[str, Any]:
    """Dask task: one static groom end to end, or the rest frame of an animated one. A groom the
    library refuses (a ``GroomError``) comes back as ``{"kind": "refused", "error": line}``: an
    ordinary outcome of a batch, which Dask would otherwise log with its traceback as a failed
    computation."""
    try:
        return _run_item(item, device)
    except GroomError as exc:
        return {"kind": "refused", "error": _one_line(exc)}


def _run_item(item: BatchItem, device: str) -> dict[str, Any]:
    """One static groom end to end, or the rest frame of an animated one (see :func:`_task_item`)."""
    device = _worker_device(device)
    from .animated import decide_on_rest, is_animated
    from .extract import extract_clumps
    from .io import read_groom, write_npz, write_usd
    from .io.usd import refuse_sources

    started = time.perf_counter()
    cpu_started = time.process_time()
    input_size, input_sha = item.input_digest()
    clump_ids = item.clump_attribute if item.clump_attribute else None
    params = _params_of(item)
    out: dict[str, Any] = {"input_size": input_size, "input_sha256": input_sha, "device": device, "worker": _where()}
    if item.frames is not None or is_animated(item.input, prim=item.prim):
        if not item.output.lower().endswith((".usd", ".usda", ".usdc")):
            raise GroomError(f"{item.input} is an animated groom; its output must be USD, not {item.output}")
        with _quiet_extract_warnings():
            decision = decide_on_rest(None if item.frames else item.input, frames=item.frames, params=params,
                                      rest_frame=item.rest_frame, prim=item.prim, device=device, clump_ids=clump_ids)
        out.update(kind="animated", decision=decision, times=decision.times, rest_seconds=time.perf_counter() - started,
                   rest_cpu_seconds=time.process_time() - cpu_started)
        return out
    groom = read_groom(item.input, prim=item.prim)
    read_done = time.perf_counter()
    with _quiet_extract_warnings():  # the item's warnings go into its manifest entry, named by input
        result = extract_clumps(groom, device=device, params=params, clump_ids=clump_ids)
    extract_done = time.perf_counter()
    refuse_sources(item.output, [item.input])  # (hard links, symbolic links, layers of the input)
    if item.output.lower().endswith(".npz"):
        size, digest = _finish_output(lambda temp: write_npz(temp, groom, result), item.output)
    else:
        size, digest = _finish_output(lambda temp: write_usd(temp, groom, result), item.output)
    done = time.perf_counter()
    out.update(kind="done", curves=groom.curve_count, points=groom.point_count, clump_count=result.clump_count,
               frames=0, output_size=size, output_sha256=digest, warnings=list(result.stats["warnings"]),
               seconds={"read": read_done - started, "extract": extract_done - read_done,
                        "write": done - extract_done, "total": done - started,
                        "cpu": time.process_time() - cpu_started})
    return out


def _task_frames(rest: dict[str, Any], times: Sequence[float], device: str) -> list | dict[str, Any]:
    """Dask task: guides, widths and radii of a chunk of frames of an animated groom. A frame the
    library refuses comes back as ``{"kind": "refused", "error": line}`` (see :func:`_task_item`),
    which the write task passes on."""
    device = _worker_device(device)
    from .animated import frames_chunk

    try:
        return frames_chunk(rest["decision"], times, device=device)
    except GroomError as exc:
        return {"kind": "refused", "error": _one_line(exc)}


def _task_write_animated(item: BatchItem, rest: dict[str, Any], *chunks: list | dict[str, Any]) -> dict[str, Any]:
    """Dask task: write an animated groom's output from its rest decision and every frame chunk
    (or pass on the first chunk's refusal, or the writer's)."""
    for chunk in chunks:
        if isinstance(chunk, dict):
            return chunk
    try:
        return _write_animated(item, rest, chunks)
    except GroomError as exc:
        return {"kind": "refused", "error": _one_line(exc)}


def _write_animated(item: BatchItem, rest: dict[str, Any], chunks: Sequence[list]) -> dict[str, Any]:
    from .animated import check_animated_output, write_animated_usd

    check_animated_output(item.output, rest["decision"])  # the input and its frames and layers, never

    started = time.perf_counter()
    cpu_started = time.process_time()
    decision = rest["decision"]
    frames = [f for chunk in chunks for f in chunk]
    size, digest = _finish_output(lambda temp: write_animated_usd(temp, decision, frames), item.output)
    write_seconds = time.perf_counter() - started
    write_cpu = time.process_time() - cpu_started
    frame_seconds = sum(f.seconds for f in frames)
    frame_cpu = sum(f.extra.get("cpu_seconds", 0.0) for f in frames)
    result = decision.result
    return {"kind": "done", "curves": int(result.clumpid.shape[0]), "points": int(decision.curve_vertex_counts.sum()),
            "clump_count": result.clump_count, "frames": len(frames), "rest_frame": decision.rest_time,
            "output_size": size, "output_sha256": digest, "warnings": list(result.stats.get("warnings", [])),
            "seconds": {"rest": rest["rest_seconds"], "frames": frame_seconds, "write": write_seconds,
                        "total": rest["rest_seconds"] + frame_seconds + write_seconds,
                        "cpu": rest["rest_cpu_seconds"] + frame_cpu + write_cpu}}


# ---------------------------------------------------------------- cluster


def _cuda_device_count() -> int:
    try:
        from .quiet import start_warp

        return int(start_warp().get_cuda_device_count())
    except Exception:  # noqa: BLE001  (no usable Warp CUDA runtime: CPU workers)
        return 0


def per_gpu_cluster(count: int):
    """A local cluster of ``count`` single-threaded worker processes, worker ``i`` seeing only GPU ``i``
    (``CUDA_VISIBLE_DEVICES=i``, set by its nanny before the worker starts), for machines without
    dask-cuda. Call it inside :func:`start_cluster`'s configuration (or use that)."""
    from distributed import Nanny, Scheduler, SpecCluster

    specs = {f"gpu-{i}": {"cls": Nanny, "options": {"nthreads": 1, "env": {"CUDA_VISIBLE_DEVICES": str(i)}}}
             for i in range(count)}
    return SpecCluster(workers=specs, scheduler={"cls": Scheduler, "options": {"dashboard_address": ":0"}})


def _check_embedded_cluster(workers: int | None, device: str) -> None:
    """Raise GroomError for fewer than one worker, or a CUDA device on a machine with none."""
    if workers is not None and workers < 1:
        raise GroomError(f"workers={workers}: an embedded cluster needs at least one worker")
    if device.startswith("cuda") and not _cuda_device_count():
        raise GroomError(f"device {device}: this machine has no CUDA device for the embedded cluster's workers "
                         f"(--device cpu, or --scheduler for a cluster with GPUs)")


def start_cluster(workers: int | None = None, *, device: str = "auto"):
    """An embedded Dask cluster of worker processes and a client to it.

    One single-threaded worker process per core on the CPU; where CUDA
    devices exist (and ``device`` is not ``"cpu"``), one worker per GPU, each
    seeing only its card through ``CUDA_VISIBLE_DEVICES`` (dask-cuda's
    ``LocalCUDACluster`` where installed); each worker holds usd-core's
    thread pool to one thread. The scheduler gives up on a task
    the first time its worker dies (``allowed-failures`` 0): :func:`run_batch`
    does the one retry itself. Tasks are handed to a worker only as it frees
    up (``worker-saturation`` 1.0), so a dying worker takes no queued item
    down with it.

    Returns:
        ``(client, cluster)``; close both when done.

    Raises:
        GroomError: Fewer than one worker, or a CUDA device asked for on a machine with none.
    """
    import dask
    from distributed import Client, LocalCluster

    _check_embedded_cluster(workers, device)
    config = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}
    gpus = 0 if device == "cpu" else _cuda_device_count()
    with dask.config.set(config):
        if gpus:
            count = min(workers or gpus, gpus)
            try:
                from dask_cuda import LocalCUDACluster
            except ImportError:
                LocalCUDACluster = None
            if LocalCUDACluster is not None:
                cluster = LocalCUDACluster(n_workers=count, threads_per_worker=1, dashboard_address=":0")
            else:
                cluster = per_gpu_cluster(count)
        else:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                                   dashboard_address=":0")
        client = Client(cluster)
    return client, cluster


# ---------------------------------------------------------------- driver


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().replace("\n", " ")
    if isinstance(exc, GroomError):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


@dataclass
class _Work:
    """A task to (re)submit: which item, which stage, the function and its arguments."""

    item: int
    stage: str
    function: Callable
    args: tuple
    attempt: int = 1


@dataclass
class _State:
    """Where one item stands."""

    started: float
    attempts: dict[str, int] = field(default_factory=dict)
    rest: Any = None  # future of the rest-frame task of an animated item
    rest_info: dict[str, Any] | None = None
    chunks: list = field(default_factory=list)
    chunks_left: int = 0
    frames_done: int = 0
    frames_total: int = 0
    finished: bool = False


def _chunks(times: list[float], size: int) -> list[list[float]]:
    return [times[i:i + size] for i in range(0, len(times), size)]


def run_batch(inputs: Iterable[str | os.PathLike] | Sequence[BatchItem], output_dir: str | os.PathLike, *,
              params: ClumpParams | None = None, client=None, scheduler: str | None = None,
              workers: int | None = None, device: str = "auto", resume: bool = False,
              output_format: str = "usd", rest_frame: float | None = None, prim: str | None = None,
              clump_attribute: str | None = None, frames_per_task: int = 8, retries: int = 1,
              manifest: str | os.PathLike | None = None,
              progress: Callable[[dict[str, Any]], None] | None = None) -> BatchSummary:
    """Clump many grooms (and every frame of animated ones) on a Dask cluster.

    Args:
        inputs: Paths, glob patterns and ``.jsonl`` manifests (see
            :func:`collect_items`), or ready :class:`BatchItem` objects.
        output_dir: Output folder (made if missing); outputs, their temporary
            files and the manifest go there.
        params: Parameters of every item (a manifest line may override fields).
        client: A ``distributed.Client`` to use (left open).
        scheduler: Address of an existing scheduler (``tcp://host:8786``),
            when no ``client`` is given. With neither, an embedded cluster is
            started (:func:`start_cluster`) and closed at the end.
        workers: Workers of the embedded cluster (default: one per core, or one per GPU).
        device: Warp device on each worker; ``"auto"``: ``cuda:0`` where the
            worker sees a GPU, else ``cpu``.
        resume: Skip items whose output on disk and manifest entry match
            (same input size and hash, same settings, same output size and hash).
        output_format: ``usd`` (default), ``usda``, ``usdc`` or ``npz``, for
            inputs without an explicit output.
        rest_frame: Animated grooms: time code the clumps are decided on
            (default: each groom's first time code).
        prim: USD inputs: read only this BasisCurves prim.
        clump_attribute: Use this curve attribute as external clump ids.
        frames_per_task: Frames of an animated groom per task.
        retries: Times an item is tried again after its worker died (default 1).
        manifest: Manifest path (default ``output_dir/warp_clumps_manifest.jsonl``).
        progress: Optional ``callback(event)``; ``event`` has ``kind``
            (``"item"`` when an item ends, ``"frames"`` when a chunk of frames
            does), ``items_done``, ``items``, ``frames_done``, ``frames`` and,
            for items, the manifest ``entry``.

    Returns:
        A :class:`BatchSummary`; its ``exit_code`` is 1 if any item failed.

    Raises:
        GroomError: Bad inputs or parameters (nothing is run), or Dask is not installed.
    """
    try:
        from distributed import Client, KilledWorker, as_completed
    except ImportError:
        raise GroomError("warp-clumps batch needs Dask distributed: pip install 'warp-clumps[batch]'") from None
    if frames_per_task < 1:
        raise GroomError(f"frames_per_task is {frames_per_task}; it must be at least 1")
    if retries < 0:
        raise GroomError(f"retries is {retries}; it must be 0 or more")
    if client is None and not scheduler:
        _check_embedded_cluster(workers, device)
    begun = time.perf_counter()
    output_dir = os.path.abspath(os.fspath(output_dir))
    inputs = list(inputs)
    if inputs and all(isinstance(i, BatchItem) for i in inputs):
        items = inputs
    else:
        items = collect_items(inputs, output_dir, params=params, output_format=output_format,
                              rest_frame=rest_frame, prim=prim, clump_attribute=clump_attribute)
    try:
        os.makedirs(output_dir, exist_ok=True)
        for item in items:
            os.makedirs(os.path.dirname(item.output), exist_ok=True)
    except OSError as exc:
        # an output folder that is a file, or one that cannot be made: the batch cannot start
        where = exc.filename or output_dir
        reason = "is a file, not a folder" if isinstance(exc, FileExistsError) else exc.strerror or str(exc)
        raise GroomFileError(f"{where}: cannot be the output folder: {reason}") from None
    manifest_path = os.path.abspath(os.fspath(manifest)) if manifest else os.path.join(output_dir, MANIFEST_NAME)
    previous = read_manifest(manifest_path) if resume else {}
    entries: list[dict[str, Any] | None] = [None] * len(items)
    to_run = []
    for i, item in enumerate(items):
        if resume and _up_to_date(item, previous.get(item.output)):
            entries[i] = dict(previous[item.output], status="skipped")
        else:
            to_run.append(i)

    remove_stale_temporaries(items[i].output for i in to_run)
    own_cluster = None
    if client is None:
        if scheduler:
            client = Client(scheduler)
            own_client = True
        else:
            client, own_cluster = start_cluster(workers, device=device)
            own_client = True
    else:
        own_client = False
    try:
        worker_count = len(client.scheduler_info().get("workers", {}))
        max_in_flight = max(1, sum(client.nthreads().values()))
        summary_entries = _drive(client, items, to_run, entries, manifest_path, device, frames_per_task, retries,
                                 max_in_flight, progress, KilledWorker, as_completed)
    finally:
        if own_client:
            client.close()
        if own_cluster is not None:
            own_cluster.close()
    return BatchSummary(summary_entries, time.perf_counter() - begun, manifest_path, worker_count)


def _drive(client, items: list[BatchItem], to_run: list[int], entries: list, manifest_path: str, device: str,
           frames_per_task: int, retries: int, max_in_flight: int, progress, KilledWorker, as_completed) -> list:
    """Submit, watch and retry the tasks of the items in ``to_run``; fill ``entries`` and the manifest."""
    queue: deque[_Work] = deque(_Work(i, "item", _task_item, (items[i], device)) for i in to_run)
    states: dict[int, _State] = {}
    running: dict[Any, _Work] = {}
    watcher = as_completed()
    counters = {"items_done": sum(e is not None for e in entries), "frames_done": 0, "frames": 0}

    def notify(kind: str, **extra: Any) -> None:
        if progress is not None:
            progress(dict(kind=kind, items=len(items), **counters, **extra))

    def submit(work: _Work) -> None:
        key = f"warp-clumps-{work.stage}-{work.item}-{work.attempt}-{uuid.uuid4().hex[:8]}"
        future = client.submit(work.function, *work.args, key=key, pure=False)
        running[future] = work
        watcher.add(future)

    def fill() -> None:
        while queue and len(running) < max_in_flight:
            work = queue.popleft()
            state = states.setdefault(work.item, _State(started=time.time()))
            if not state.finished:
                submit(work)

    def finish(index: int, status: str, info: dict[str, Any] | None = None, error: str | None = None) -> None:
        state = states[index]
        if state.finished:
            return
        state.finished = True
        item = items[index]
        remove_temporaries(item.output)
        entry: dict[str, Any] = {"input": item.input, "output": item.output, "status": status,
                                 "settings": item.settings(), "attempts": max(state.attempts.values(), default=1)}
        info = dict(info or {})
        for key in ("kind", "decision", "times", "rest_seconds", "rest_cpu_seconds"):
            info.pop(key, None)
        if state.rest_info is not None:
            for key in ("input_size", "input_sha256", "device", "worker"):
                info.setdefault(key, state.rest_info.get(key))
        entry.update(info)
        if "input_size" not in entry and item.inputs_exist():
            entry["input_size"], entry["input_sha256"] = item.input_digest()
        if error is not None:
            entry["error"] = error
        entry["started"] = state.started
        entry["finished"] = time.time()
        entries[index] = entry
        for message in entry.get("warnings", []):
            _log.warning("%s: %s", item.input, message)
        state.rest, state.chunks = None, []
        with open(manifest_path, "a", encoding="utf-8") as f:
            f.write(json.dumps(entry, sort_keys=True) + "\n")
        counters["items_done"] += 1
        notify("item", entry=entry)

    fill()
    while running:
        future = next(watcher)
        work = running.pop(future)
        state = states[work.item]
        state.attempts[work.stage] = max(state.attempts.get(work.stage, 0), work.attempt)
        if state.finished:
            future.release()
            fill()
            continue
        if future.status == "error":
            exc = future.exception()
            if isinstance(exc, KilledWorker):
                remove_temporaries(items[work.item].output)
                if work.attempt <= retries:
                    _log.warning("%s: its worker died during %s; trying again", items[work.item].input, work.stage)
                    queue.appendleft(dataclasses.replace(work, attempt=work.attempt + 1))
                else:
                    finish(work.item, "failed", error=f"a worker died each of the {work.attempt} times "
                                                      f"this item's {work.stage} step ran")
            else:
                finish(work.item, "failed", error=_one_line(exc))
        elif future.status != "finished":
            finish(work.item, "failed", error=f"its task was {future.status}")
        elif work.stage == "item":
            info = future.result()
            if info["kind"] == "refused":
                finish(work.item, "failed", error=info["error"])
            elif info["kind"] == "done":
                finish(work.item, "ok", info)
            else:
                state.rest = future
                state.rest_info = info
                chunks = _chunks(info["times"], frames_per_task)
                state.chunks = [None] * len(chunks)
                state.chunks_left = len(chunks)
                state.frames_total = len(info["times"])
                counters["frames"] += state.frames_total
                for n, chunk in enumerate(chunks):
                    queue.append(_Work(work.item, f"frames{n}", _task_frames, (future, chunk, device)))
        elif work.stage.startswith("frames"):
            n = int(work.stage[len("frames"):])
            state.chunks[n] = future
            state.chunks_left -= 1
            frames = len(work.args[1])
            state.frames_done += frames
            counters["frames_done"] += frames
            notify("frames", input=items[work.item].input, item_frames_done=state.frames_done,
                   item_frames=state.frames_total)
            if state.chunks_left == 0:
                queue.appendleft(_Work(work.item, "write", _task_write_animated,
                                       (items[work.item], state.rest, *state.chunks)))
        elif work.stage == "write":
            info = future.result()
            if info["kind"] == "refused":
                finish(work.item, "failed", error=info["error"])
            else:
                finish(work.item, "ok", info)
        fill()
    return entries
