#!/usr/bin/env python
"""Registers, spills and SASS instruction counts of the blend kernels for sm_90, without a GPU.

    python benchmarks/kernel_resources.py [--channels 0,4] [--caps -,64,80] [--forward-caps default,32] [--json PATH]

Warp's wheel builds PTX through its own NVRTC with no driver (``wp.compile_aot_module(..., device=None,
arch=90)``, as ``tests/test_cuda_codegen.py`` does); the CUDA toolkit's ``ptxas`` assembles it for sm_90 and
reports registers and spills, and ``cuobjdump -sass`` lists the machine instructions (counted by opcode). Needs
``ptxas`` and ``cuobjdump`` on PATH (``cuobjdump`` also comes in PyPI's ``nvidia-cuda-cuobjdump`` wheel). When
the toolkit's ptxas is older than Warp's NVRTC, the PTX header's version is lowered to what ptxas accepts
(``--ptx-version``, default 9.0 for CUDA 13.0), which works while the code uses nothing newer.

Per variant (the adjoint with the reduce-scatter or the lane sums, the forward; the trainer's settings: no
depth gradient, the colour statistic): registers, spill bytes, static SASS instructions, the length and the
shared loads of the per-entry loop (the shortest loop holding the falloff's MUFU.EX2), the most frequent
opcodes, and the blocks an SM fits by registers alone (a 256-thread block needs ``256 * regs`` of its 65536;
the blend's 20 KiB shared batch buffer allows 4).
Static counts are not run time: the hot loop's share is what matters (read the ``.sass`` files it leaves in
``--work``).
"""

import argparse
import collections
import json
import os
import re
import shutil
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")

SM_REGISTERS = 65536
BLOCK_THREADS = 256  # one 16x16 tile per block (kernels/blend.py)


def assemble(kernel, work: str, ptx_version: str) -> dict:
    """Build ``kernel``'s module to PTX, assemble it for sm_90, and count what ptxas and the SASS say."""
    import warp as wp

    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    paths = wp.compile_aot_module(kernel.module, device=None, arch=90, module_dir=work, use_ptx=True)
    ptx = open(paths[0], "rb").read().replace(b"\0", b"").decode()
    ptx = re.sub(r"^\.version \d+\.\d+", f".version {ptx_version}", ptx, flags=re.M)
    with open(os.path.join(work, "k.ptx"), "w") as f:
        f.write(ptx)
    cubin = os.path.join(work, "k.cubin")
    r = subprocess.run(["ptxas", "-arch=sm_90", "-v", os.path.join(work, "k.ptx"), "-o", cubin],
                       capture_output=True, text=True)  # fmt: skip
    if r.returncode != 0:
        raise SystemExit(f"ptxas failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    regs = int(re.search(r"Used (\d+) registers", r.stderr).group(1))
    spill = int(re.search(r"(\d+) bytes spill stores", r.stderr).group(1))
    sass = subprocess.run(["cuobjdump", "-sass", cubin], capture_output=True, text=True, check=True).stdout
    with open(os.path.join(work, "k.sass"), "w") as f:
        f.write(sass)
    ops = collections.Counter(m.group(2) for m in (re.match(r"\s+/\*[0-9a-f]{4}\*/\s+(@!?U?P\w+\s+)?([A-Z0-9_]+)", ln)
                                                   for ln in sass.splitlines()) if m)  # fmt: skip
    loop_len, loop_lds = hot_loop(sass)
    return dict(registers=regs, spill_bytes=spill, instructions=sum(ops.values()), hot_loop_instructions=loop_len,
                hot_loop_shared_loads=loop_lds, register_blocks_per_sm=SM_REGISTERS // (BLOCK_THREADS * max(regs, 1)),
                top_opcodes=dict(ops.most_common(10)))  # fmt: skip


def hot_loop(sass: str) -> tuple:
    """(instructions, shared loads) of the shortest loop (a backward branch's span) holding the falloff's
    MUFU.EX2: the per-entry loop over a batch. (0, 0) when none is found."""
    ins = [(int(m.group(1), 16), m.group(2).strip()) for m in
           (re.match(r"\s*/\*([0-9a-f]{4,})\*/\s+(.*?);", ln) for ln in sass.splitlines()) if m]  # fmt: skip
    best = (0, 0)
    for addr, text in ins:
        m = re.search(r"BRA (?:\S+, )?0x([0-9a-f]+)", text)
        if not m or int(m.group(1), 16) >= addr:
            continue
        body = [t for a, t in ins if int(m.group(1), 16) <= a <= addr]
        if any("MUFU.EX2" in t for t in body) and (best[0] == 0 or len(body) < best[0]):
            best = (len(body), sum(t.split()[0].startswith("LDS") or " LDS" in t for t in body))
    return best


def _cap(text: str, default):
    """A --caps entry: 'default', '-' (uncapped) or a register count."""
    return default if text == "default" else (None if text == "-" else int(text))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--channels", default="0,4", help="extra channel counts (the trainer's deferred render: 4)")
    ap.add_argument("--caps", default="default", help="backward register caps: 'default', '-' (none) or numbers")
    ap.add_argument("--forward-caps", default="default", help="forward register caps, the same way")
    ap.add_argument("--ptx-version", default="9.0")
    ap.add_argument("--work", default="/tmp/warpgs_kernel_resources")
    ap.add_argument("--json", default=os.path.join(RESULTS, "kernel_resources.json"), help="'': no file")
    args = ap.parse_args(argv)
    for tool in ("ptxas", "cuobjdump"):
        if shutil.which(tool) is None:
            raise SystemExit(f"error: {tool} not on PATH (the CUDA toolkit; cuobjdump: pip install nvidia-cuda-cuobjdump)")

    from warpgs._warp import init_warp
    from warpgs.kernels import blend

    init_warp()
    default_cap = blend.MAX_REGISTERS_BACKWARD
    default_forward_cap = blend.MAX_REGISTERS_FORWARD
    rows = []
    print(f"{'kernel':<22} {'E':>2} {'cap':>4} {'regs':>4} {'spill B':>7} {'SASS':>5} {'loop':>4} {'LDS':>3} "
          f"{'blocks/SM':>9}  top opcodes")  # fmt: skip

    def report(name, E, kernel, cap):
        res = assemble(kernel, os.path.join(args.work, f"{name}_E{E}_cap{cap}"), args.ptx_version)
        rows.append(dict(kernel=name, channels=E, cap=cap, **res))
        top = " ".join(f"{k}:{v}" for k, v in list(res["top_opcodes"].items())[:6])
        print(f"{name:<22} {E:>2} {str(cap):>4} {res['registers']:>4} {res['spill_bytes']:>7} "
              f"{res['instructions']:>5} {res['hot_loop_instructions']:>4} {res['hot_loop_shared_loads']:>3} "
              f"{res['register_blocks_per_sm']:>9}  {top}")  # fmt: skip

    for E in (int(c) for c in args.channels.split(",")):
        for cap_s in args.forward_caps.split(","):
            blend.MAX_REGISTERS_FORWARD = _cap(cap_s, default_forward_cap)
            report("forward", E, blend.blend_kernels(E, False, 0, BLOCK_THREADS, True, True)[0],
                   blend.MAX_REGISTERS_FORWARD)
        blend.MAX_REGISTERS_FORWARD = default_forward_cap
        for cap_s in args.caps.split(","):
            cap = _cap(cap_s, default_cap)
            blend.MAX_REGISTERS_BACKWARD = cap
            for name, scatter in (("adjoint_scatter", True), ("adjoint_lanesums", False)):
                report(name, E, blend.blend_kernels(E, False, 0, BLOCK_THREADS, True, scatter)[1], cap)
    blend.MAX_REGISTERS_BACKWARD = default_cap
    if args.json:
        from bench_raster import write_results

        write_results(args.json, dict(arch="sm_90", block_threads=BLOCK_THREADS, rows=rows))


if __name__ == "__main__":
    main()
