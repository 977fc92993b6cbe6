"""Where the whole hop's compiled program is large, on this machine's backend: the 1 s planar hop
(batch 2, every metric, design values constant) lowered and compiled; the HLO's computations and
instructions before and after XLA's optimisation, the largest computations, and for the largest
fusions the operations they hold by JAX name (README, "Issue 13's goals ... seventeenth
session"). ``python -m experiments.hop_hlo_size [N_FUSIONS]``."""
import collections
import re
import sys

import jax
import jax.numpy as jnp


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
    jax.config.update("jax_enable_x64", True)
    import skippy_jax as sj
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    p = sj.load("models/skippy2d.toml")
    plant = SP.build_skippy_plant(p, step="planar")
    tree = SC.build_controller_tree(p)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    prof = jnp.asarray(H.DEFAULT_PROFILE)
    cfg = H.HopConfig(t_total=1.0)
    f = jax.vmap(lambda s: H.hop_rollout(plant, tree, p, s * prof, config=cfg, ref=ref)[1])
    lo = jax.jit(f).lower(jnp.ones(2))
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
