"""Registers and stack frame of every kernel of warp_clumps as compiled for CUDA, read on a machine
with no GPU: each kernel module is compiled ahead of time for one architecture (Warp's
``compile_aot_module`` through NVRTC) and the counts are read from the cubin's ``.nv.info``
attributes (EIATTR_REGCOUNT, EIATTR_FRAME_SIZE). A kernel's registers bound its blocks on a
multiprocessor (65,536 registers: 2 blocks of 256 threads at 128 a thread, 3 at 80, 4 at 64); a
frame over 0 is local memory, spilled registers among it. Kernel names are printed without
Warp's hash suffix, with the cap in force (``kernels/registers.py``, ``WARP_CLUMPS_MAX_REGISTERS``);
generic kernels with no overload (``labels.gather``) are not compiled ahead of time and are not
listed. Warp's own start-up output goes to stderr.

Usage: python benchmarks/kernel_registers.py [--arch 90] [--min-registers 0]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import re
import struct
import sys
import tempfile
from pathlib import Path

MODULES = ("agglomerate", "centroid", "device_groom", "extract", "generate", "labels", "link", "neighbours",
           "replay", "resample", "select", "width")


# .nv.info attribute formats (their payload sizes) and the two attributes read
_NO_VALUE, _BYTE_VALUE, _HALF_VALUE, _SIZED_VALUE = 0x01, 0x02, 0x03, 0x04
_ATTRIBUTES = {0x2F: "regs", 0x12: "frame"}  # EIATTR_REGCOUNT, EIATTR_FRAME_SIZE


def parse(path: Path) -> dict:
    """``{symbol: {"regs": n, "frame": bytes}}`` from a cubin's ``.nv.info`` sections (64-bit ELF)."""
    data = Path(path).read_bytes()
    if data[:5] != b"\x7fELF\x02":
        raise ValueError(f"{path} is not a 64-bit ELF cubin")
    section_offset = struct.unpack_from("<Q", data, 0x28)[0]
    entry_size, count, names_index = struct.unpack_from("<HHH", data, 0x3A)
    # (name, offset, size, link) of each section header: sh_name at 0, sh_offset, sh_size, sh_link at 24
    headers = [section_offset + i * entry_size for i in range(count)]
    sections = [struct.unpack_from("<I", data, h) + struct.unpack_from("<QQI", data, h + 24) for h in headers]

    def text(table_offset: int, at: int) -> str:
        start = table_offset + at
        return data[start:data.index(b"\0", start)].decode()

    names_offset = sections[names_index][1]
    named = [(text(names_offset, name), offset, size, link) for name, offset, size, link in sections]
    _, symbols_offset, symbols_size, strings_index = next(s for s in named if s[0] == ".symtab")
    strings_offset = sections[strings_index][1]
    symbols = [text(strings_offset, struct.unpack_from("<I", data, symbols_offset + 24 * i)[0])
               for i in range(symbols_size // 24)]
    result: dict = {}
    for name, offset, size, _ in named:
        if not name.startswith(".nv.info"):
            continue
        at, end = offset, offset + size
        while at < end:
            form, attribute = data[at], data[at + 1]
            if form == _SIZED_VALUE:
                length = struct.unpack_from("<H", data, at + 2)[0]
                payload, at = data[at + 4:at + 4 + length], at + 4 + length
            else:
                at += {_NO_VALUE: 2, _BYTE_VALUE: 3, _HALF_VALUE: 4}.get(form, 2)
                continue
            if attribute in _ATTRIBUTES and len(payload) >= 8:
                symbol, value = struct.unpack_from("<II", payload)
                result.setdefault(symbols[symbol], {})[_ATTRIBUTES[attribute]] = value
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arch", type=int, default=90, help="compute capability as a number: 80, 90, 100, ...")
    parser.add_argument("--min-registers", type=int, default=0, help="list only kernels with at least this many")
    args = parser.parse_args()
    with contextlib.redirect_stdout(sys.stderr):
        import warp as wp

        wp.config.quiet = True
        wp.init()
        from warp_clumps.kernels.registers import CAPS
    with tempfile.TemporaryDirectory() as out:
        print(f"# kernel registers, sm_{args.arch}, Warp {wp.config.version}")
        print(f"# {'module':12s} {'kernel':36s} registers  frame (bytes)  cap")
        for name in MODULES:
            module = importlib.import_module(f"warp_clumps.kernels.{name}")
            try:
                with contextlib.redirect_stdout(sys.stderr):
                    cubins = wp.compile_aot_module(module, device=None, arch=args.arch, module_dir=Path(out) / name)
            except Exception as error:  # an architecture NVRTC does not know, no NVRTC
                print(f"kernel_registers.py: cannot compile {name} for sm_{args.arch}: {error}", file=sys.stderr)
                return 2
            for cubin in cubins:
                for symbol, counts in sorted(parse(cubin).items()):
                    if "_cuda_kernel_forward" not in symbol or counts.get("regs", 0) < args.min_registers:
                        continue
                    kernel = re.sub(r"_[0-9a-f]{8}$", "", symbol.split("_cuda_kernel_forward")[0])
                    cap = CAPS.get(kernel) or "-"
                    print(f"  {name:12s} {kernel:36s} {counts.get('regs', 0):9d}  {counts.get('frame', 0):13d}  {cap}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
