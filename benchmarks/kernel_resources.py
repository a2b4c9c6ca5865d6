"""Registers and stack of every CUDA kernel of dem_warp, read from an sm_XX build -- no GPU needed.

    python benchmarks/kernel_resources.py [--arch 90] [--block 256]

Each kernel module is compiled ahead of time with NVRTC (``wp.compile_aot_module``, cubin) into a
temporary folder, and the cubin's ELF is read: a kernel's register count from its ``.nv.info`` REGCOUNT
attribute, its stack frame from FRAME_SIZE (the layout of those records: format byte, attribute byte,
then for format 0x04 a 16-bit size and the value -- here the kernel's symbol index and the number).  Prints a table with the resident warps per SM that the registers allow for blocks of
``--block`` threads (H100 / sm_90: 65 536 registers and 64 warps an SM, registers allocated per warp in
units of 256), i.e. the occupancy limit the registers set -- the number issue 11 asks about.
"""
from __future__ import annotations

import argparse
import struct
import tempfile
from pathlib import Path

EIATTR_FRAME_SIZE = 0x11
EIATTR_REGCOUNT = 0x2F
FMT_SIZES = {0x01: 0, 0x02: 1, 0x03: 2}  # EIFMT_NVAL, BVAL, HVAL: value bytes after (fmt, attr); SVAL: 0x04


def _sections(data: bytes):
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    secs = []
    for k in range(shnum):
        name, typ, flags, _addr, off, size, link, info, _al, entsize = struct.unpack_from("<IIQQQQIIQQ", data,
                                                                                         shoff + k * shentsize)
        secs.append(dict(name=name, type=typ, flags=flags, off=off, size=size, link=link, info=info, entsize=entsize))
    strtab = secs[shstrndx]

    def sname(o, tab=strtab):
        end = data.index(b"\0", tab["off"] + o)
        return data[tab["off"] + o:end].decode()

    for s in secs:
        s["sname"] = sname(s["name"])
    return secs, sname


def cubin_resources(path) -> dict:
    """{kernel name: {"registers": int, "frame": int}} from a cubin (ELF64)."""
    data = Path(path).read_bytes()
    secs, sname = _sections(data)
    symtab = next(s for s in secs if s["type"] == 2)  # SHT_SYMTAB
    strs = secs[symtab["link"]]
    syms = []
    for k in range(symtab["size"] // 24):
        st_name, = struct.unpack_from("<I", data, symtab["off"] + 24 * k)
        syms.append(sname(st_name, strs))
    out = {}
    info = next((s for s in secs if s["sname"] == ".nv.info"), None)
    if info is not None:
        p, end = info["off"], info["off"] + info["size"]
        while p + 2 <= end:
            fmt, attr = data[p], data[p + 1]
            if fmt == 0x04:
                size, = struct.unpack_from("<H", data, p + 2)
                if attr in (EIATTR_REGCOUNT, EIATTR_FRAME_SIZE) and size == 8:
                    sym, val = struct.unpack_from("<II", data, p + 4)
                    key = "registers" if attr == EIATTR_REGCOUNT else "frame"
                    out.setdefault(syms[sym], {})[key] = val
                p += 4 + size
            else:
                p += 2 + max(FMT_SIZES.get(fmt, 2), 2)
    return out


def resident_warps(registers: int, block: int, regs_per_sm=65536, max_warps=64, unit=256) -> int:
    """Warps an SM holds for blocks of ``block`` threads at ``registers`` a thread (registers alone)."""
    per_warp = -(-registers * 32 // unit) * unit
    warps_per_block = -(-block // 32)
    blocks = regs_per_sm // (per_warp * warps_per_block) if per_warp else max_warps // warps_per_block
    return min(blocks * warps_per_block, max_warps)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", type=int, default=90)
    ap.add_argument("--block", type=int, default=256, help="threads a block (Warp's default: 256)")
    a = ap.parse_args(argv)
    import warp as wp
    wp.config.quiet = True
    wp.init()
    import dem_warp.broadphase
    import dem_warp.kernels.bonds
    import dem_warp.kernels.forces
    import dem_warp.kernels.integrate
    import dem_warp.kernels.neighbors
    import dem_warp.kernels.probes
    import dem_warp.kernels.walls
    F = dem_warp.kernels.forces
    # the force kernel's CUDA variants (full list; with and without probes, the bonded-pair check and the plates'
    # plane -- CUDA's default is with it since 2026-12-23: forces.ForceOptions.plates), each its
    # own module (forces.force_kernel_for), then the modules of the other kernels
    mods = [(f"forces[probes={int(p)},bond check={int(c)},plates={int(pl)}]",
             F.force_kernel_for(0, p, c, plates=pl).module)
            for pl in (False, True) for p in (False, True) for c in (False, True)]
    mods += [(m.__name__.split(".")[-1], m) for m in (F, dem_warp.kernels.bonds, dem_warp.kernels.integrate,
                                                       dem_warp.kernels.neighbors, dem_warp.kernels.walls,
                                                       dem_warp.kernels.probes, dem_warp.broadphase)]
    print(f"# CUDA kernels of dem_warp, sm_{a.arch} cubin (NVRTC, Warp {wp.config.version}), blocks of {a.block}")
    print("| module | kernel | registers | stack frame [B] | resident warps / SM (of 64) |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for k, (label, m) in enumerate(mods):
            d = Path(tmp) / str(k)
            wp.compile_aot_module(m, arch=a.arch, use_ptx=False, module_dir=str(d))
            for cubin in sorted(d.glob("*.cubin")):
                for name, r in sorted(cubin_resources(cubin).items()):
                    if "registers" not in r:
                        continue
                    regs = r["registers"]
                    short = name.split("_cuda_kernel")[0].rsplit("_", 1)[0]
                    warps = resident_warps(regs, a.block)
                    print(f"| {label} | {short} | {regs} | {r.get('frame', '?')} | {warps} |")


if __name__ == "__main__":
    main()
