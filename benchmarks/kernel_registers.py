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

def parse(path: Path) -> dict:
    """``{symbol: {"regs": n, "frame": bytes, "stack": bytes}}`` from a cubin's ``.nv.info`` sections."""
    data = Path(path).read_bytes()
    assert data[:4] == b'\x7fELF'
    is64 = data[4] == 2
    assert is64
    e_shoff, = struct.unpack_from('<Q', data, 0x28)
    e_shentsize, e_shnum, e_shstrndx = struct.unpack_from('<HHH', data, 0x3A)
    secs = []
    for i in range(e_shnum):
        off = e_shoff + i * e_shentsize
        name, typ, flags, addr, offset, size, link, info, align, entsize = struct.unpack_from('<IIQQQQIIQQ', data, off)
        secs.append(dict(name=name, type=typ, offset=offset, size=size, link=link, info=info, entsize=entsize))
    shstr = secs[e_shstrndx]
    def sname(o):
        s = data[shstr['offset'] + o:]
        return s[:s.index(b'\0')].decode()
    for s in secs:
        s['sname'] = sname(s['name'])
    symtab = next(s for s in secs if s['sname'] == '.symtab')
    strtab = secs[symtab['link']]
    syms = []
    for i in range(symtab['size'] // 24):
        st_name = struct.unpack_from('<IBBHQQ', data, symtab['offset'] + 24 * i)[0]
        n = data[strtab['offset'] + st_name:]
        syms.append(n[:n.index(b'\0')].decode())
    result = {}
    for s in secs:
        if not s['sname'].startswith('.nv.info'):
            continue
        o, end = s['offset'], s['offset'] + s['size']
        while o < end:
            fmt, attr = data[o], data[o + 1]
            if fmt == 0x04:  # EIFMT_SVAL
                size, = struct.unpack_from('<H', data, o + 2)
                payload = data[o + 4:o + 4 + size]
                o += 4 + size
            elif fmt == 0x03:  # EIFMT_HVAL
                payload = data[o + 2:o + 4]
                o += 4
            elif fmt == 0x02:  # EIFMT_BVAL
                payload = data[o + 2:o + 3]
                o += 3
            else:  # EIFMT_NVAL
                payload = b''
                o += 2
            if attr in (0x2f, 0x23, 0x12) and len(payload) >= 8:  # REGCOUNT, MAX_STACK_SIZE, FRAME_SIZE
                sym, val = struct.unpack_from('<II', payload)
                key = {0x2f: 'regs', 0x23: 'stack', 0x12: 'frame'}[attr]
                result.setdefault(syms[sym], {})[key] = val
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
