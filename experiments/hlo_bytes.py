"""The memory traffic of a GPU program's kernels, estimated from its optimised HLO (a dump of
``experiments.gpu_aot_compile`` with ``SKIPPY_AOT_DUMP=DIR``): for every kernel a computation
launches (a fusion, custom call or copy: as ``gpu_aot_compile.loop_kernels`` counts them), the
bytes of its result plus those of its operands, summed per computation and per ``while`` loop
(times its known trip count); an in-place dynamic-update-slice counts its update twice (read,
written), not its buffer. An upper bound of what the kernels move through the card's memory
(a fusion that slices an operand reads less than all of it; a cache may serve a repeated read),
but the same bound for every variant of one program, so a way to compare variants without a card.

    python experiments/hlo_bytes.py HLO_TXT [BATCH]

prints the tree of loops with each computation's kernels, bytes per launch of the computation
and, divided by BATCH (default 16384), per batch element, with the fused operations (:func:`work`);
then the heaviest kernels of the two innermost loop bodies. The rate a memory-bound batched loop can reach is about the card's bandwidth over
its bytes per element-step (H100 SXM 3.35 TB/s, H200 4.8 TB/s)."""
from __future__ import annotations

import re
import sys
from pathlib import Path

_BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2, "s32": 4, "u32": 4, "f32": 4,
          "s64": 8, "u64": 8, "f64": 8, "c64": 8, "c128": 16}
_ARRAY = re.compile(r"\b(pred|[suf]\d+|bf16|c64|c128)\[([\d,]*)\]")
_KERNEL = re.compile(r"\s*(?:ROOT )?%(\S+) = (.*?) (fusion|custom-call|copy|copy-start)\((.*?)\)")
_DEF = re.compile(r"\s*(?:ROOT )?%(\S+) = (.*?) [\w\-]+\(")


def _arrays(shape: str) -> list[tuple[str, int]]:
    """(element type, element count) of each array of an HLO shape (a tuple: all of them)."""
    out = []
    for dt, dims in _ARRAY.findall(shape):
        n = 1
        for d in filter(None, dims.split(",")):
            n *= int(d)
        out.append((dt, n))
    return out


def shape_bytes(shape: str) -> int:
    """Bytes of an HLO shape's arrays (a tuple: all of its elements)."""
    return sum(n * _BYTES[dt] for dt, n in _arrays(shape))


def parse(hlo: str) -> dict:
    """{computation: [instruction lines]} of an HLO module's text."""
    comps, name = {}, None
    for line in hlo.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)
        if m and not line.startswith(" "):
            name = m.group(1)
            comps[name] = [line]
        elif name and line.startswith("  "):
            comps[name].append(line)
    return comps


_FREE = ("parameter", "constant", "tuple", "get-tuple-element", "bitcast")


def elements(shape: str) -> int:
    """Elements of an HLO shape's largest array."""
    return max((n for _, n in _arrays(shape)), default=0)


def loops(lines: list[str]) -> list[tuple[int | None, str]]:
    """(known trip count, None when XLA gives none; body computation) of each ``while`` in one
    computation's instructions."""
    out = []
    for line in lines:
        m = re.search(r" while\(.*body=%?([\w.\-]+)", line)
        if m:
            t = re.search(r'"known_trip_count":\{"n":"(\d+)"', line)
            out.append((int(t.group(1)) if t else None, m.group(1)))
    return out


def entry(hlo: str) -> str:
    """The name of an HLO module's entry computation."""
    return re.search(r"^ENTRY %?([\w.\-]+) ", hlo, re.M).group(1)


def threads(line: str, shapes: dict) -> int:
    """The threads a kernel instruction ``line`` runs, as XLA's GPU emitters launch them: one per
    element of its result (a loop fusion), of its update (an in-place dynamic-update-slice) or of
    its largest array (a reduction, a transpose: threads over the input)."""
    k = _KERNEL.match(line)
    ops = re.findall(r"%([\w.\-]+)", k.group(4))
    sizes = [elements(shapes.get(o, "")) for o in ops]
    if "dynamic_update_slice" in k.group(1):  # in place: the threads run over the update, not the buffer
        return max((e for e, o in zip(sizes, ops) if shapes.get(o, "") != k.group(2)), default=0)
    if "kind=kLoop" in line:
        return elements(k.group(2))
    return max([elements(k.group(2))] + sizes)


def work(comps: dict, line: str, shapes: dict) -> int:
    """A kernel's operations as a GPU fusion runs them: every instruction of its fused computation
    (but parameters, constants, tuples, bitcasts) once per thread (:func:`threads`), which is how
    XLA's emitter recomputes a fused producer in each thread that needs it. A rough count (a
    reduction's threads, a dot's tiling are not modelled), to find the kernels where the work is."""
    m = re.search(r"calls=%?([\w.\-]+)", line)
    if not m or m.group(1) not in comps:
        return 0
    n = sum(1 for fl in comps[m.group(1)][1:]
            if (d := re.match(r"\s*(?:ROOT )?%\S+ = .*? ([\w\-]+)\(", fl)) and d.group(1) not in _FREE)
    return n * threads(line, shapes)


def shapes_of(lines: list[str]) -> dict:
    """{name: shape} of a computation's parameters and instructions."""
    shapes = {}
    m = re.match(r"^(?:ENTRY )?%?[\w.\-]+ \((.*)\) -> ", lines[0])
    if m:  # the computation's parameters: name: shape
        for pm in re.finditer(r"([\w.\-]+): ((?:\([^)]*\))|[^,()]+(?:\{[^}]*\})?)", m.group(1)):
            shapes[pm.group(1)] = pm.group(2)
    for line in lines[1:]:
        d = _DEF.match(line)
        if d:
            shapes[d.group(1)] = d.group(2)
    return shapes


def kernels(lines: list[str], comps: dict) -> list[tuple[str, int, int]]:
    """(name, bytes, work) of each kernel in one computation: bytes of its result plus operands,
    :func:`work`."""
    shapes = shapes_of(lines)
    out = []
    for line in lines[1:]:
        k = _KERNEL.match(line)
        if not k:
            continue
        ops = re.findall(r"%([\w.\-]+)", k.group(4))
        sizes = [shape_bytes(shapes.get(o, "")) for o in ops]
        res = shape_bytes(k.group(2))
        if "dynamic_update_slice" in k.group(1) and res in sizes:
            # in place: the buffer (the operand of the result's shape) is neither read nor written
            # whole; the update and the indices are read and the update's bytes written
            sizes.remove(res)
            b = 2 * sum(sizes)
        else:
            b = res + sum(sizes)
        out.append((k.group(1), b, work(comps, line, shapes)))
    return out


def tree(comps: dict, c: str, batch: int, depth: int = 0, rows=None) -> tuple[int, list]:
    """Bytes of one run of computation ``c`` (its kernels and its loops, times their trip counts);
    prints one line per computation, indented by loop depth."""
    rows = [] if rows is None else rows
    ks = kernels(comps[c], comps)
    own = sum(k[1] for k in ks)
    ops = sum(k[2] for k in ks)
    inner = 0
    print(f"{'  ' * depth}{c}: {len(ks)} kernels, {own / 1e6:.3f} MB a run ({own / batch / 1e3:.1f} kB, "
          f"{ops / batch:.0f} fused ops an element)")
    rows.append((depth, c, ks))
    for n, body in loops(comps[c]):
        print(f"{'  ' * depth}  {n or '?'} x")
        b, _ = tree(comps, body, batch, depth + 1, rows)
        inner += (n or 1) * b  # an unknown trip count counted once
    return own + inner, rows


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    hlo = Path(argv[0]).read_text()
    batch = int(argv[1]) if len(argv) > 1 else 16384
    comps = parse(hlo)
    total, rows = tree(comps, entry(hlo), batch)
    print(f"whole program: {total / 1e9:.2f} GB ({total / batch / 1e6:.2f} MB an element)")
    for depth, c, ks in rows[-2:]:  # the last two bodies walked: for the hop, its two innermost loops
        print(f"{c}: the 8 heaviest of its {len(ks)} kernels by bytes, then by fused ops (an element):")
        for name, b, w in sorted(ks, key=lambda x: -x[1])[:8]:
            print(f"  {b / batch / 1e3:8.2f} kB {w / batch:8.0f} ops  {name}")
        for name, b, w in sorted(ks, key=lambda x: -x[2])[:8]:
            print(f"  {w / batch:8.0f} ops {b / batch / 1e3:8.2f} kB  {name}")


if __name__ == "__main__":
    main()
