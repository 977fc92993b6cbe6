"""Where the whole hop's compiled program is large, on this machine's backend: the 1 s planar hop
(batch 2, every metric, design values constant) lowered and compiled; the HLO's computations and
instructions before and after XLA's optimisation, the largest computations, and for the largest
fusions the operations they hold by JAX name (README, "Issue 13's goals ... seventeenth
session"). ``python -m experiments.hop_hlo_size [N_FUSIONS]``."""
import collections
import re
import sys

import jax


def computations(text: str) -> dict:
    """{computation name: instruction count} of an HLO module's text."""
    out, cur = {}, None
    for line in text.split("\n"):
        m = re.match(r"^(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if m:
            cur = m.group(2)
            out[cur] = 0
        elif cur and "=" in line:
            out[cur] += 1
    return out


def main(n_fusions: int = 6) -> None:
    from experiments.hop_compile_once import hop_fn, setup

    f, args = hop_fn(setup(), "const")
    lo = jax.jit(f).lower(*args)
    pre = lo.as_text(dialect="hlo")
    post = lo.compile().as_text()
    for name, t in (("pre-optimisation HLO", pre), ("optimised HLO", post)):
        cs = computations(t)
        print(f"{name}: {len(cs)} computations, {sum(cs.values())} instructions, {t.count(' while(')} while loops")
        for k, v in sorted(cs.items(), key=lambda kv: -kv[1])[:8]:
            print(f"    {v:6d} {k}")
    sizes = computations(post)
    top = {k for k, _ in sorted(((k, v) for k, v in sizes.items() if k.startswith("fused")), key=lambda kv: -kv[1])[:n_fusions]}
    for b in re.split(r"\n(?=\S)", post):
        m = re.match(r"%?([\w.\-]+) ", b)
        if m and m.group(1) in top:
            ops = collections.Counter(re.sub(r"\d+", "", x) for x in re.findall(r'op_name="([^"]+)"', b))
            print(m.group(1), sizes[m.group(1)], "instructions;", "; ".join(f"{n} x {k}" for k, n in ops.most_common(4)))


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:2]))
