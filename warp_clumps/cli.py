"""The ``warp-clumps`` command."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import os
import re
import sys
import time
from typing import Sequence

from . import synthetic
from .errors import GroomError
from .params import BINNINGS, MODES, ClumpParams

__all__ = ["main"]

# the demo groom's largest size (about 16 points a curve: 10M curves hold about 2 GB of points)
DEMO_MAX_CURVES = 10_000_000
_HELP = {
    "neighbours": "K nearest roots compared per curve",
    "samples": "arc-length samples per curve",
    "sample_start": "arc fraction skipped at the root when comparing trajectories, in [0, 1)",
    "threshold": "relative trajectory distance (fraction of curve length) under which clumps merge; "
                 "--max-member-distance often stops merges first, so larger clumps need both raised",
    "min_clump_size": "clumps with fewer curves are dissolved into the nearest larger clump",
    "max_member_distance": "chaining guard: no merge whose clump's mean member distance to its centroid "
                           "trajectory would pass this (fraction of length); 0 = plain union-find",
    "search_window": "pair distance: segments searched either side of the same arc length; 0 = all (exact)",
    "straightness_bias": "selection: weight preferring straighter guides",
    "length_bias": "selection: weight preferring longer guides",
    "min_length_ratio": "selection: members shorter than this fraction of the clump's longest are not eligible",
    "guide_points": "generation: points per generated guide",
    "generate_binning": "generation: arc (bins by arc length along the clump) or planes (across its direction)",
    "smoothing_iterations": "generation: Laplacian smoothing passes",
    "smoothing_strength": "generation: step of each smoothing pass, in [0, 1]",
    "slab_fraction": "clump width: slab thickness as a fraction of the guide's arc length",
    "clump_count": "guide budget: exactly this many clumps, in place of the threshold cut; 0 = off",
    "curves_per_guide": "guide budget: one clump per this many curves; 0 = off",
}


class _Bar:
    """A one-line progress display on stderr, one stage at a time (on a terminal, or with
    WARP_CLUMPS_PROGRESS=1); summary lines go to stderr unless ``--quiet``."""

    def __init__(self, quiet: bool) -> None:
        self.show_lines = not quiet
        self.show_bar = not quiet and (sys.stderr.isatty() or os.environ.get("WARP_CLUMPS_PROGRESS") == "1")
        self.start = time.perf_counter()

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.show_bar:
            return
        filled = int(fraction * 20)
        elapsed = time.perf_counter() - self.start
        sys.stderr.write(f"\r{stage:<14} [{'#' * filled}{'.' * (20 - filled)}] {elapsed:6.1f}s")
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()

    def say(self, message: str) -> None:
        if self.show_lines:
            sys.stderr.write(message + "\n")


def _add_parameters(parser: argparse.ArgumentParser) -> None:
    defaults = ClumpParams()
    group = parser.add_argument_group("clustering and guide parameters")
    for f in dataclasses.fields(ClumpParams):
        if f.name in ("mode", "clump_attribute"):
            continue
        value = getattr(defaults, f.name)
        if f.name == "generate_binning":
            group.add_argument("--generate-binning", choices=BINNINGS, default=value,
                               help=f"{_HELP[f.name]} (default {value})")
            continue
        group.add_argument(f"--{f.name.replace('_', '-')}", type=type(value), default=value,
                           metavar="N" if isinstance(value, int) else "X",
                           help=f"{_HELP[f.name]} (default {value})")


def _params(args: argparse.Namespace) -> ClumpParams:
    names = [f.name for f in dataclasses.fields(ClumpParams) if f.name not in ("mode", "clump_attribute")]
    return ClumpParams(**{n: getattr(args, n) for n in names}, mode=args.mode, clump_attribute=args.clump_attribute)


class _OneLineParser(argparse.ArgumentParser):
    """Usage errors in one line (then exit 2), as every other error of the CLI; ``--help`` shows usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(prog="warp-clumps",
                                     description="Clumps and simulation guides from a groom, on NVIDIA Warp.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_OneLineParser)
    for name, help_text in (("extract", "cluster a groom file and write USD with clumps and guides"),
                            ("demo", "run the whole job on an embedded synthetic groom")):
        p = sub.add_parser(name, help=help_text)
        if name == "extract":
            p.add_argument("input", help="groom file: .usd/.usda/.usdc, .hair, .data, .bin, .tfx, .ply or .npz")
            p.add_argument("-o", "--output", required=True, help="output .usd/.usda/.usdc (or .npz)")
            p.add_argument("--prim", help="USD input: read only the BasisCurves prim at this path")
            p.add_argument("--time", type=float, help="USD input: time code of the points")
            p.add_argument("--clump-attribute", default=None, metavar="NAME",
                           help="use this curve attribute as external clump ids instead of clustering")
        else:
            p.add_argument("-o", "--output-dir", default="warp_clumps_demo", help="folder for demo.usda and demo.png")
            p.add_argument("--curves", type=int, default=20000,
                           help=f"curves in the demo groom (default 20000, at most {DEMO_MAX_CURVES})")
            p.add_argument("--kind", default="head_hair", choices=list(synthetic.KINDS),
                           help="synthetic groom: head_hair (combed head hair), flat_fur (short fur on a flat "
                                "patch), curly_hair (helical curls), partial_fur (fur whose tips close in only "
                                "partly) or sparse_guides (a few hundred guide-like strands) (default head_hair)")
        p.add_argument("--mode", choices=MODES, default="select",
                       help="select an existing curve or generate one per clump")
        p.add_argument("--device", default="cpu", help="Warp device: cpu or cuda:0 (default cpu)")
        p.add_argument("--preview", metavar="PNG", help="write a preview image")
        p.add_argument("--report", metavar="JSON", help="write clump statistics as JSON")
        p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
        p.add_argument("--verbose", action="store_true",
                       help="show Warp's own output (its banner, module loads, CUDA driver warning)")
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        _add_parameters(p)
    _add_batch_parser(sub)
    return parser


def _process_runs(pid: int) -> bool:
    """Whether process ``pid`` runs (or may: one we may not signal counts as running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OverflowError, OSError):  # PermissionError among them
        return True
    return True


def _remove_stale_partials(path: str) -> None:
    """Remove partial files of ours beside ``path`` left by processes that no longer run
    (``.NAME.PID.partial.EXT``, ``NAME.PID.partial.EXT``, and the USD writer's own partial name
    around the CLI's, ``..NAME.PID.partial.PID.partial.EXT``)."""
    directory, base = os.path.split(path)
    stem = os.path.splitext(base)[0]
    pattern = re.compile(rf"^\.*(?:{re.escape(base)}|{re.escape(stem)})((?:\.\d+\.partial(?:\.\w+)?)+)$")
    try:
        names = os.listdir(directory or ".")
    except OSError:
        return
    for name in names:
        match = pattern.match(name)
        if not match:
            continue
        pids = [int(pid) for pid in re.findall(r"\.(\d+)\.partial", match.group(1))]
        if not pids or any(pid == os.getpid() or _process_runs(pid) for pid in pids):
            continue  # a process that still runs may be writing it
        with contextlib.suppress(OSError):
            os.remove(os.path.join(directory, name))


def _check_outputs(outputs: dict[str, str], inputs: list[str], make_folder: str | None = None) -> None:
    """Every output resolved and checked before the job: not an input nor a layer of one, not
    another output, its folder existing (or ``make_folder``, made later) and writable."""
    from .io.usd import refuse_sources

    seen: dict[str, str] = {}
    resolved_inputs = [os.path.realpath(i) for i in inputs]
    for label, path in outputs.items():
        real = os.path.realpath(path)
        if real in resolved_inputs or any(os.path.exists(i) and os.path.exists(real) and os.path.samefile(i, real)
                                          for i in inputs):
            raise GroomError(f"{path}: the {label} would overwrite the input")
        refuse_sources(path, inputs)  # a layer a USD input is composed from
        if real in seen:
            raise GroomError(f"{path}: the {label} and the {seen[real]} are the same file")
        seen[real] = label
        if os.path.isdir(real):
            raise GroomError(f"{path}: the {label} is a folder")
        folder = os.path.dirname(real)
        if make_folder is not None and folder == os.path.realpath(make_folder) and not os.path.exists(folder):
            folder = os.path.dirname(folder)
        if not os.path.isdir(folder):
            raise GroomError(f"{path}: the folder {folder} does not exist")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise GroomError(f"{path}: the folder {folder} is not writable")


def _version() -> str:
    from importlib import metadata

    from . import __version__

    try:
        warp_version = metadata.version("warp-lang")
    except metadata.PackageNotFoundError:
        warp_version = "not installed"
    return f"warp-clumps {__version__} (Warp {warp_version})"


def _check_device(device: str, verbose: bool) -> None:
    """Start Warp (quietly unless ``verbose``) and refuse a device it does not have, before any work."""
    from .quiet import show_warp_output, start_warp

    show_warp_output(verbose)
    wp = start_warp()
    try:
        wp.get_device(device)
    except (RuntimeError, ValueError) as exc:  # Warp's errors for unknown devices
        hint = ""
        if str(device).startswith("cuda") and wp.get_cuda_device_count() == 0:
            hint = "; Warp finds no CUDA device on this machine (no NVIDIA driver or GPU): use --device cpu"
        raise GroomError(f"device {device!r} is not available: {exc}{hint}") from None


def _size_histogram(sizes) -> dict[str, list[int]]:
    """Clump sizes as ``{"size": [...], "clumps": [...]}``: how many clumps have each size."""
    import numpy as np

    values, counts = np.unique(np.asarray(sizes), return_counts=True)
    return {"size": values.tolist(), "clumps": counts.tolist()}


def _write_report(path: str, result, params: ClumpParams, elapsed: float, curves: int) -> None:
    stats = dict(result.stats)
    sizes = stats.pop("clump_sizes", None)
    report = dict(stats, seconds=elapsed, device=result.device, curves=curves, params=dataclasses.asdict(params))
    report["min_clump_size"] = params.min_clump_size
    if sizes is not None:
        report["clump_size_histogram"] = _size_histogram(sizes)
        report.setdefault("clumps_under_min_size", int((sizes < params.min_clump_size).sum()))
    report["warnings"] = list(stats.get("warnings", []))
    with open(path, "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")


def _sizes_line(result, params: ClumpParams) -> str:
    sizes = result.stats.get("clump_sizes")
    if sizes is None or not len(sizes):
        return ""
    under = int((sizes < params.min_clump_size).sum())
    return (f" (sizes {int(sizes.min())} to {int(sizes.max())}, mean {float(sizes.mean()):.1f}; "
            f"{under} under the minimum {params.min_clump_size})")


def _run(args: argparse.Namespace, bar: _Bar) -> int:
    if args.command == "batch":
        return _run_batch(args, bar)
    from .extract import external_clump_labels, extract_clumps
    from .io import read_groom, write_npz, write_usd
    from .io.usd import check_usd_names
    from .preview import write_preview
    from .synthetic import make_groom

    clump_attribute = getattr(args, "clump_attribute", None)
    args.clump_attribute = clump_attribute or "clumpid"
    params = _params(args)
    make_folder = None
    if args.command == "demo":
        if not 1 <= args.curves <= DEMO_MAX_CURVES:
            raise GroomError(f"--curves {args.curves}: the demo makes 1 to {DEMO_MAX_CURVES:,} curves (for a "
                             f"larger groom, extract your own file)")
        if os.path.exists(args.output_dir) and not os.path.isdir(args.output_dir):
            raise GroomError(f"{args.output_dir}: is a file; the demo writes into a folder (-o FOLDER)")
        make_folder = args.output_dir
        output = os.path.join(args.output_dir, "demo.usda")
        preview = args.preview or os.path.join(args.output_dir, "demo.png")
        inputs: list[str] = []
    else:
        output = args.output
        if not output.lower().endswith((".usd", ".usda", ".usdc", ".npz")):
            raise GroomError(f"{output}: the output must end in .usd, .usda, .usdc or .npz")
        usd_input = args.input.lower().endswith((".usd", ".usda", ".usdc", ".usdz"))
        if not usd_input and (args.prim is not None or args.time is not None):
            raise GroomError(f"{args.input}: --prim and --time apply to USD input only")
        preview = args.preview
        inputs = [args.input]
    outputs = {"output": output}
    if preview:
        if not preview.lower().endswith(".png"):
            raise GroomError(f"{preview}: the preview is a PNG image and must end in .png")
        outputs["preview"] = preview
    if args.report:
        if not args.report.lower().endswith(".json"):
            raise GroomError(f"{args.report}: the report is JSON and must end in .json")
        outputs["report"] = args.report
    _check_outputs(outputs, inputs, make_folder)
    _check_device(args.device, args.verbose)
    run_started = time.perf_counter()
    bar("read", 0.0)
    if args.command == "demo":
        groom = make_groom(args.kind, args.curves).groom
    else:
        groom = read_groom(args.input, prim=args.prim, time=args.time)
        _say_if_animated(args, bar)
    bar("read", 1.0)
    if not output.lower().endswith(".npz"):
        check_usd_names(groom, output)  # before the job, not once it has run
    if clump_attribute:
        # a missing or malformed id attribute is the one line this run prints
        external_clump_labels(groom, True, params.clump_attribute)
    bar.say(f"{groom.curve_count} curves, {groom.point_count} points on {args.device}")
    started = time.perf_counter()
    result = extract_clumps(groom, device=args.device, params=params,
                            clump_ids=True if clump_attribute else None, progress=bar)
    elapsed = time.perf_counter() - started
    if make_folder is not None:
        os.makedirs(make_folder, exist_ok=True)
    for path in outputs.values():
        _remove_stale_partials(path)
    # every file is written beside its target under a partial name, and renamed over the targets
    # only once all of them were written: a failure leaves none of them
    partial = {label: os.path.join(os.path.dirname(path), f".{os.path.basename(path)}.{os.getpid()}.partial"
                                   f"{os.path.splitext(path)[1]}") for label, path in outputs.items()}
    try:
        bar("write", 0.0)
        if output.lower().endswith(".npz"):
            write_npz(partial["output"], groom, result)
        else:
            write_usd(partial["output"], groom, result)
        if preview:
            bar("write", 0.5)
            write_preview(partial["preview"], groom, result)
        if args.report:
            try:
                _write_report(partial["report"], result, params, elapsed, groom.curve_count)
            except OSError as exc:
                raise GroomError(f"{args.report}: could not write the report: {exc}") from None
        for label, path in outputs.items():
            os.replace(partial[label], path)
        bar("write", 1.0)
    except GroomError as exc:
        # a writer names the file it wrote, which is the partial one beside the user's
        message = str(exc)
        for label, path in outputs.items():
            message = message.replace(partial[label], path)
        raise type(exc)(message) from None
    except OSError as exc:
        raise GroomError(f"could not write the outputs: {exc}") from None
    finally:
        for temp in partial.values():
            with contextlib.suppress(OSError):
                os.remove(temp)
    total = time.perf_counter() - run_started
    clumps = f"{result.clump_count} clump{'' if result.clump_count == 1 else 's'}"
    written = list(outputs.values())
    wrote = written[0] if len(written) == 1 else ", ".join(written[:-1]) + " and " + written[-1]
    bar.say(f"{clumps} in {elapsed:.2f}s{_sizes_line(result, params)}; wrote {wrote}"
            f" ({total:.1f}s in all, reading and writing included)")
    return 0


# ---------------------------------------------------------------- batch


def _add_batch_parser(sub) -> None:
    p = sub.add_parser("batch", help="clump many grooms (and every frame of animated USD grooms) on Dask")
    p.add_argument("inputs", nargs="+", help="groom files, glob patterns ('shots/**/*.usd'), or .jsonl manifests "
                                             "of {input, output, parameters, rest_frame, prim, clump_attribute}")
    p.add_argument("-o", "--output-dir", required=True, help="folder for the outputs and the manifest")
    p.add_argument("--scheduler", metavar="ADDRESS", help="existing Dask scheduler (tcp://host:8786); "
                                                         "default: an embedded cluster on this machine")
    p.add_argument("--workers", type=int, metavar="N",
                   help="embedded cluster: workers (default one per core, or per GPU)")
    p.add_argument("--device", default="auto", help="Warp device on each worker: auto (cuda:0 where the worker "
                                                    "sees a GPU, else cpu), cpu or cuda:0 (default auto)")
    p.add_argument("--resume", action="store_true", help="skip items whose output and manifest entry match")
    p.add_argument("--format", default="usd", choices=["usd", "usda", "usdc", "npz"],
                   help="output format (default usd)")
    p.add_argument("--manifest", metavar="JSONL", help="manifest path (default OUTPUT_DIR/warp_clumps_manifest.jsonl)")
    p.add_argument("--rest-frame", type=float, metavar="T", help="animated grooms: time code the clumps are "
                                                                 "decided on (default each groom's first)")
    p.add_argument("--frames-per-task", type=int, default=8, metavar="N",
                   help="animated grooms: frames per task (default 8)")
    p.add_argument("--prim", help="USD inputs: read only the BasisCurves prim at this path")
    p.add_argument("--clump-attribute", default=None, metavar="NAME",
                   help="use this curve attribute as external clump ids instead of clustering")
    p.add_argument("--mode", choices=MODES, default="select", help="select an existing curve or generate one per clump")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    _add_parameters(p)


def _say_if_animated(args: argparse.Namespace, bar: _Bar) -> None:
    """Say when the input is an animated USD groom: extract clumps one frame of it."""
    from .animated import is_animated, time_codes

    if args.input.lower().endswith((".usd", ".usda", ".usdc", ".usdz")) and is_animated(args.input, prim=args.prim):
        times = time_codes(args.input, prim=args.prim)
        at = "its default points" if args.time is None else f"time {args.time:g}"
        bar.say(f"{args.input} is animated ({len(times)} time samples, {times[0]:g} to {times[-1]:g}): clumping "
                f"{at} only; 'warp-clumps batch' decides on a rest frame and writes guides on every frame")


def _run_batch(args: argparse.Namespace, bar: _Bar) -> int:
    from .batch import run_batch

    try:
        import distributed  # noqa: F401  (imported first: it sets its own log level on import)
    except ImportError:
        raise GroomError("warp-clumps batch needs Dask distributed: pip install 'warp-clumps[batch]'") from None
    if not getattr(args, "debug", False):
        logging.getLogger("distributed").setLevel(logging.ERROR)
    clump_attribute = args.clump_attribute
    args.clump_attribute = clump_attribute or "clumpid"
    params = _params(args)

    def progress(event: dict) -> None:
        if event["kind"] == "frames":
            bar(f"frames {event['frames_done']}/{event['frames']}", event["frames_done"] / max(event["frames"], 1))
            return
        entry = event["entry"]
        name = os.path.basename(entry["input"])
        if entry["status"] == "ok":
            frames = f", {entry['frames']} frames" if entry.get("frames") else ""
            detail = f"{entry['clump_count']} clumps{frames}, {entry['seconds']['total']:.2f}s"
        else:
            detail = entry.get("error", "")
        bar.say(f"[{event['items_done']}/{event['items']}] {entry['status']} {name}: {detail}")

    summary = run_batch(args.inputs, args.output_dir, params=params, scheduler=args.scheduler, workers=args.workers,
                        device=args.device, resume=args.resume, output_format=args.format,
                        rest_frame=args.rest_frame, prim=args.prim, clump_attribute=clump_attribute,
                        frames_per_task=args.frames_per_task, manifest=args.manifest, progress=progress)
    bar.say(summary.describe())
    for entry in summary.failed:
        error = entry.get("error", "")
        # most errors name the file themselves
        where = "" if error.startswith(entry["input"]) else f"{entry['input']}: "
        print(f"warp-clumps: failed: {where}{error}", file=sys.stderr)
    return summary.exit_code


# the parameters whose names the library's messages give as Python names (min_clump_size=5), which
# the command line's messages give as its flags (--min-clump-size=5); one-word names (threshold)
# are also plain words in those messages and stay as they are, and a name inside a path or file
# name (min_clump_size.tfx, /runs/clump_count/) is left alone
_PARAMETERS = sorted((f.name for f in dataclasses.fields(ClumpParams)), key=len, reverse=True)
_FLAG_NAMES = re.compile(r"(?<![\w/\\.-])(" + "|".join(n for n in _PARAMETERS if "_" in n) + r")(?![\w/\\.-])")
# "name (--flag)" and "name (--flag, more)", where a message names both
_NAME_AND_FLAG = re.compile(r"(?<![\w/\\.-])(" + "|".join(_PARAMETERS) + r") \((--[a-z-]+)(\)|, )")
# "parameter name=value", the library's message of a value out of its range: every name, one word
# or several, is the flag there (the other rules leave one-word names, ordinary words elsewhere)
_PARAMETER_VALUE = re.compile(r"(?<=parameter )(" + "|".join(_PARAMETERS) + r")(?==)")


def flag_names(message: str) -> str:
    """``message`` with the parameters it names written as this command's flags."""
    def both(m: re.Match) -> str:
        if m.group(2) != "--" + m.group(1).replace("_", "-"):
            return m.group(0)
        return m.group(2) if m.group(3) == ")" else m.group(2) + " ("

    def flag(m: re.Match) -> str:
        return "--" + m.group(1).replace("_", "-")

    return _FLAG_NAMES.sub(flag, _NAME_AND_FLAG.sub(both, _PARAMETER_VALUE.sub(flag, message)))


class _FlagNames(logging.Filter):
    """Log records of the library (its warnings) with the parameters named as flags."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name.startswith("warp_clumps"):
            if isinstance(record.msg, str):
                record.msg = flag_names(record.msg)
            if isinstance(record.args, tuple):
                # (a batch item's warning is its path, then the library's message)
                record.args = tuple(flag_names(a) if isinstance(a, str) else a for a in record.args)
        return True


@contextlib.contextmanager
def _flag_names_in_warnings():
    """Within the block, the root logger's handlers print the library's warnings with flags; the
    filters are taken off again (a caller's own handlers keep no trace of the command)."""
    added = []
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, _FlagNames) for f in handler.filters):
            flag_filter = _FlagNames()
            handler.addFilter(flag_filter)
            added.append((handler, flag_filter))
    try:
        yield
    finally:
        for handler, flag_filter in added:
            handler.removeFilter(flag_filter)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``warp-clumps`` command; returns the exit code."""
    args = _parser().parse_args(argv)
    debug = getattr(args, "debug", False)
    logging.basicConfig(level=logging.DEBUG if debug else logging.WARNING, format="%(levelname)s: %(message)s")
    bar = _Bar(args.quiet)
    try:
        with _flag_names_in_warnings():
            return _run(args, bar)
    except GroomError as exc:
        if debug:
            raise
        print(f"warp-clumps: error: {flag_names(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warp-clumps: interrupted", file=sys.stderr)
        return 130
    except MemoryError as exc:
        if debug:
            raise
        print(f"warp-clumps: error: out of host memory ({exc}): the groom is too large for this machine",
              file=sys.stderr)
        return 1
    except Exception as exc:  # any other failure is still one line unless --debug
        if debug:
            raise
        print(f"warp-clumps: internal error: {type(exc).__name__}: {exc} (run with --debug for a traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
