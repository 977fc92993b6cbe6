"""The float64 arithmetic a GPU program's kernels issue, counted in their PTX, and the rate that
bounds: for a program compiled by ``experiments.gpu_aot_compile`` with both
``SKIPPY_AOT_DUMP=HLO_DIR`` (the optimised HLO) and ``XLA_FLAGS=--xla_dump_to=PTX_DIR`` (XLA's
dump, with one ``.ptx`` per kernel group), each kernel's float64 instructions per thread (its
PTX, straight-line for a loop fusion) times its threads (:func:`hlo_bytes.threads`), summed over
the loop tree of ``hlo_bytes``. ``ptxas -v`` (CUDA's, for sm_90a) adds each kernel's registers
and spills.

    python experiments/ptx_work.py HLO_TXT PTX_DIR [BATCH]

The division and square root are PTX macros (a reciprocal estimate and Newton steps): each is
counted as ``MACRO_COST`` FP64 instructions. An H100 SXM issues 64 FP64 operations a clock on
each of its 132 SMs (1.98 GHz boost: 1.67e13 a second; the H200 the same), so a kernel needs at
least its float64 instructions / 1.67e13 s. What the count leaves out: integer and predicate work,
memory, the launch; so it bounds the rate from above, and it says whether FP64 arithmetic is near
the card's limit."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import hlo_bytes as hb  # noqa: E402

MACRO_COST = {"div": 10, "sqrt": 10, "rcp": 6, "rsqrt": 6}  # FP64 instructions a PTX macro expands to (estimate)
FP64_PER_S = 64 * 132 * 1.98e9  # H100 SXM: FP64 lanes x SMs x boost clock


def ptx_f64(ptx_dir: str) -> dict[str, int]:
    """{kernel: FP64 instructions per thread} from every ``.ptx`` under ``ptx_dir`` (static
    counts: the instructions of each ``.entry`` whose type is .f64, macros weighted)."""
    out = {}
    for f in sorted(Path(ptx_dir).glob("*.ptx")):
        name = None
        for line in f.read_text().splitlines():
            m = re.match(r"\.visible \.entry (\S+)\(", line) or re.match(r"\.entry (\S+)\(", line)
            if m:
                name = m.group(1)
                out[name] = 0
                continue
            if name is None:
                continue
            tok = line.strip().split(None, 1)
            if not tok or not tok[0].endswith(".f64") or tok[0].startswith(("ld.", "st.", "mov.", "selp.", "cvt.")):
                continue
            op = tok[0].split(".")[0]
            out[name] += MACRO_COST.get(op, 1)
    return out


def ptxas_info(ptx_dir: str) -> dict[str, tuple[int, int, int]]:
    """{kernel: (registers, spill stores, spill loads) bytes} from ``ptxas -v -arch=sm_90a``."""
    info = {}
    if shutil.which("ptxas") is None:
        print("ptx_work: no ptxas on PATH (CUDA's); registers and spills left out", file=sys.stderr)
        return info
    for f in sorted(Path(ptx_dir).glob("*.ptx")):
        r = subprocess.run(["ptxas", "-arch=sm_90a", "-v", str(f), "-o", "/dev/null"], capture_output=True, text=True)
        for m in re.finditer(r"Compiling entry function '(\S+)'.*?(\d+) bytes spill stores, (\d+) bytes spill loads"
                             r"\s+ptxas info\s+: Used (\d+) registers", r.stderr, re.S):
            info[m.group(1)] = (int(m.group(4)), int(m.group(2)), int(m.group(3)))
    return info


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    hlo = Path(argv[0]).read_text()
    f64, info = ptx_f64(argv[1]), ptxas_info(argv[1])
    batch = int(argv[2]) if len(argv) > 2 else 16384
    comps = hb.parse(hlo)

    def body(c: str, depth: int) -> float:
        shapes = hb.shapes_of(comps[c])
        total, rows = 0.0, []
        for line in comps[c][1:]:
            k = hb._KERNEL.match(line)
            if not k:
                continue
            name = k.group(1).replace(".", "_").replace("-", "_")
            n = f64.get(name, 0) * hb.threads(line, shapes)
            rows.append((n, k.group(1), info.get(name)))
            total += n
        print(f"{'  ' * depth}{c}: {len(rows)} kernels, {total / batch:.0f} FP64 instructions an element, "
              f">= {total / FP64_PER_S * 1e6:.1f} us a run at the FP64 peak")
        for n, name, inf in sorted(rows, key=lambda r: -r[0])[:5]:
            print(f"{'  ' * depth}    {n / batch:8.0f}  {name}  (registers, spill stores, loads: {inf})")
        for n, b in hb.loops(comps[c]):
            total += (n or 1) * body(b, depth + 1)  # an unknown trip count counted once
        return total

    total = body(hb.entry(hlo), 0)
    print(f"whole program: {total:.3e} FP64 instructions, >= {total / FP64_PER_S:.3f} s at the FP64 peak "
          f"({total / batch:.3e} an element)")
    spills = {k: v for k, v in info.items() if v[1] or v[2]}
    print(f"kernels that spill: {len(spills)} of {len(info)}: {spills}")


if __name__ == "__main__":
    main()
