"""Where one learner update's time goes, by removing parts, on one pinned core.

Every figure is microseconds per update (or per operation), the best of a few timed
runs of `--scan` updates inside one jitted `lax.scan`, XLA on one thread, pinned to
the first allowed core, at `--batch` on a 100,000-transition buffer:

- the whole update as the study runs it (`replay.buffer_sample` + `ddpg.update`);
- the update on a fixed batch (no sampling), and with the Gumbel noise removed too
  (what is left is the networks: forward, backward, Adam, Polyak);
- sampling alone (indices + gather) and the indices alone;
- the Gumbel noise of one update alone (actor and target actor, 2 x batch x 5);
- the same draws through plain `jax.random` keys (jax's CPU Threefry lowering, a
  rolled loop) for comparison with `mixreplay.rng.fast_key`;
- what parts cost (not semantics): the update without its ReLUs, and with linear
  networks, plain SGD and neither noise nor softmax (the products, the sampling, the
  losses and Polyak only);
- the dense layers alone (`jnp.dot` at the update's shapes) and XLA's dot rate;
- with `--xla-profile`, XLA's own profile of the whole update: every XLA:CPU thunk
  (fusion, product, gather) of one traced run, grouped by the part of the update it
  belongs to (from the HLO's op names) and by kind (products in YNNPACK fusions,
  products in Eigen, element-wise loops, gathers). Tracing itself slows every thunk,
  so the figures are scaled to the untraced time of the whole update (the many small
  thunks suffer most from tracing, so their shares are upper bounds). A fusion that
  holds products counts for the part of its first product (e.g. the target actor's
  Gumbel noise, fused with its forward pass).

    python benchmarks/update_profile.py [--batch 1024] [--scan 200] [--xla-profile]

Last line: one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


class _Timer:
    """Interleaved timing: every case is compiled first, then timed round-robin
    `rounds` times, keeping the best. The clock is the process's CPU time (XLA runs on
    one thread): on a machine shared with other jobs, wall time mostly measures how
    often the scheduler lets this process run."""

    def __init__(self, n: int):
        self.n, self.cases = n, {}

    def add(self, name: str, body, carry) -> None:
        """A case: `body(carry, key) -> carry`, scanned over n keys in one jitted call."""
        import jax

        f = jax.jit(lambda c, ks: jax.lax.scan(lambda c, k: (body(c, k), None), c, ks)[0])
        keys = jax.random.split(jax.random.PRNGKey(0), self.n)
        jax.block_until_ready(f(carry, keys))
        self.cases[name] = (f, carry, keys)

    def run(self, rounds: int) -> dict[str, float]:
        """Best microseconds per iteration of every case."""
        import jax

        best = dict.fromkeys(self.cases, float("inf"))
        for _ in range(rounds):
            for name, (f, carry, keys) in self.cases.items():
                t = time.process_time()
                jax.block_until_ready(f(carry, keys))
                best[name] = min(best[name], (time.process_time() - t) / self.n * 1e6)
        return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--scan", type=int, default=100, help="updates per jitted call")
    ap.add_argument("--rounds", type=int, default=10, help="timed calls per case (best kept)")
    ap.add_argument("--xla-profile", action="store_true",
                    help="also trace the update with jax.profiler and print XLA's per-thunk "
                         "breakdown by part of the update and by kind")
    args = ap.parse_args(argv)
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    import jax
    import jax.numpy as jnp

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from train_throughput import _flops, _random_transitions, dot_rates

    import mixreplay.agent.ddpg as ddpg
    from mixreplay.data.replay import buffer_from_transitions, buffer_sample
    from mixreplay.env.core import EnvParams
    from mixreplay.rng import fast_key

    b, n = args.batch, args.scan
    obs_dim = EnvParams().obs_dim
    cfg = ddpg.LearnerConfig(batch_size=b)
    buf = buffer_from_transitions(_random_transitions(100_000, obs_dim, 0))
    state = ddpg.init_learner(jax.random.PRNGKey(0), obs_dim, cfg)
    fixed = buffer_sample(jax.random.PRNGKey(1), buf, b)
    us: dict[str, float] = {}

    def full(s, k):
        ks, ku = jax.random.split(k)
        return ddpg.update(s, buffer_sample(ks, buf, b), ku)[0]

    def fixed_batch(s, k):
        return ddpg.update(s, fixed, k)[0]

    timer = _Timer(n)
    timer.add("update (sample + update)", full, state)
    timer.add("update on a fixed batch", fixed_batch, state)
    real_gumbel = ddpg.gumbel_softmax
    ddpg.gumbel_softmax = lambda key, logits, t=1.0: jax.nn.softmax(logits / t, axis=-1)
    try:
        timer.add("update on a fixed batch, no Gumbel noise", fixed_batch, state)
    finally:
        ddpg.gumbel_softmax = real_gumbel

    # What parts cost, not semantics: the whole update (sampling included) without the
    # ReLUs, and with linear networks, plain SGD and neither noise nor softmax (what is
    # left: the products, the sampling, the losses and Polyak).
    import optax

    import mixreplay.agent.networks as networks

    real_relu, real_opt = networks.relu, ddpg._optimizer
    try:
        networks.relu = lambda x: x
        timer.add("update without ReLUs (identity)", full, state)
        ddpg._optimizer = lambda c: optax.sgd(c.lr)
        ddpg.gumbel_softmax = lambda key, logits, t=1.0: logits
        ddpg._init_learner.clear_cache()  # SGD's state, not Adam's
        sgd_state = ddpg.init_learner(jax.random.PRNGKey(0), obs_dim, cfg)
        timer.add("update, linear networks, SGD, no noise or softmax", full, sgd_state)
    finally:
        networks.relu, ddpg._optimizer, ddpg.gumbel_softmax = real_relu, real_opt, real_gumbel
        ddpg._init_learner.clear_cache()

    c0 = jnp.float32(0)
    size = buf.size
    def summed(draw):
        return lambda c, k: c + jnp.sum(draw(k)).astype(jnp.float32)

    timer.add("sampling alone (indices + gather)",
              summed(lambda k: buffer_sample(k, buf, b).obs[:, 0]), c0)
    timer.add("indices alone, jax.random keys",
              summed(lambda k: jax.random.randint(k, (b,), 0, size)), c0)
    timer.add("Gumbel noise alone (2 x batch x 5), jax.random keys",
              summed(lambda k: jax.random.gumbel(k, (2, b, 5))), c0)
    timer.add("indices alone, fast_key",
              summed(lambda k: jax.random.randint(fast_key(k), (b,), 0, size)), c0)
    timer.add("Gumbel noise alone (2 x batch x 5), fast_key",
              summed(lambda k: jax.random.gumbel(fast_key(k), (2, b, 5))), c0)
    base = jax.random.randint(jax.random.PRNGKey(3), (b,), 0, size)

    def gather(c, k):
        # Indices from the key by one add (no PRNG), so the gather is not hoisted.
        idx = (base + (jax.random.key_data(k)[0] % 1024).astype(jnp.int32)) % size
        return c + jnp.sum(jax.tree.map(lambda a: a[idx], buf.data).obs[:, 0])

    timer.add("gather alone (7 fields)", gather, c0)
    us.update(timer.run(args.rounds))
    flops = _flops(jax.jit(full), state, jax.random.PRNGKey(2))
    rates = dot_rates(b, obs_dim, seconds=1.0)
    rest = us["update on a fixed batch, no Gumbel noise"]
    res = {
        "batch": b, "obs_dim": obs_dim, "us": us,
        "sampling_us": us["update (sample + update)"] - us["update on a fixed batch"],
        "noise_us": us["update on a fixed batch"] - rest,
        "networks_us": rest,
        "flops_per_update": flops, **rates,
        "updates_per_s": 1e6 / us["update (sample + update)"],
    }
    if flops:
        res["gflops_update"] = flops / us["update (sample + update)"] / 1e3
        res["gflops_networks"] = flops / rest / 1e3
    if args.xla_profile:
        full_scan = jax.jit(lambda c, ks: jax.lax.scan(lambda c, k: (full(c, k), None), c, ks)[0])
        res["xla_profile_us"] = xla_profile(full_scan, state, jax.random.split(
            jax.random.PRNGKey(0), n), n, us["update (sample + update)"])
    for k, v in us.items():
        print(f"{k:58s} {v:9.1f} us")
    for k in ("sampling_us", "noise_us", "networks_us"):
        print(f"{k:58s} {res[k]:9.1f} us")
    for k, v in res.items():
        if k.startswith(("gflops", "dot_", "numpy_")):
            print(f"{k:58s} {v:9.1f}")
    print(json.dumps(res))
    return 0


def _hlo_parts(hlo: str) -> dict[str, tuple[str, str]]:
    """Instruction name -> (part of the update, kind), from the optimised HLO text."""
    import re

    fused: dict[str, list[str]] = {}  # fused computation -> op names of its products
    current = None
    for line in hlo.splitlines():
        head = re.match(r"^%?([\w.\-]+) \(.*\) -> .* \{$", line)
        if head:
            current = head.group(1)
            fused[current] = []
        elif current and re.search(r" dot\(", line):
            m = re.search(r'op_name="([^"]*)"', line)
            fused[current].append(m.group(1) if m else "")
    parts = {}
    for line in hlo.splitlines():
        m = re.match(r"^\s*(?:ROOT )?%([\w.\-]+) = \S+ ([\w\-]+)\(", line)
        if not m:
            continue
        name, op = m.groups()
        op_name = re.search(r'op_name="([^"]*)"', line)
        op_name = op_name.group(1) if op_name else ""
        calls = re.search(r"calls=%([\w.\-]+)", line)
        dots = fused.get(calls.group(1), []) if calls else []
        if op == "dot":
            dots = [op_name]
        where = dots[0] if dots else op_name
        if "__ynn_fusion" in line:
            kind = "products (YNNPACK)" if dots else "other (YNNPACK)"
        elif dots:
            kind = "products (Eigen)"
        elif "gather" in name or "gather" in op_name:
            kind = "gather"
        else:
            kind = "element-wise"
        if "_gumbel" in where or "_uniform" in where:
            part = "Gumbel noise"
        elif "gather" in where or "_randint" in where or "gather" in name:
            part = "sampling"
        elif "Actor" in where or "Critic" in where:
            net = "actor" if "Actor" in where else "critic"
            if "transpose(" in where:
                part = f"{net} backward"
            elif "jvp(" in where:
                part = f"{net} forward"
            else:
                part = f"target {net} forward"
        else:
            part = "losses, Adam, clipping, Polyak, keys"
        parts[name] = (part, kind)
    return parts


def xla_profile(f, carry, keys, n: int, untraced_us: float) -> dict[str, float]:
    """XLA's per-thunk profile of `f(carry, keys)` (n updates), printed by part and kind,
    scaled so that the thunks sum to `untraced_us` per update."""
    import collections
    import glob
    import gzip
    import tempfile

    import jax

    jax.block_until_ready(f(carry, keys))
    parts = _hlo_parts(f.lower(carry, keys).compile().as_text())
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            jax.block_until_ready(f(carry, keys))
        (path,) = glob.glob(os.path.join(d, "**", "perfetto_trace.json.gz"), recursive=True)
        with gzip.open(path) as fh:
            trace = json.load(fh)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    by_part, by_kind = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and e.get("name") in parts:
            part, kind = parts[e["name"]]
            by_part[part] += e["dur"]
            by_kind[kind] += e["dur"]
    traced = sum(by_part.values())  # microseconds of all n updates
    out = {}
    print(f"XLA's profile of one update (traced {traced / n:.0f} us, scaled to the "
          f"untraced {untraced_us:.0f} us)")
    for title, table in (("part", by_part), ("kind", by_kind)):
        for k, v in table.most_common():
            us = untraced_us * v / traced
            out[f"{title}: {k}"] = us
            print(f"  {title}: {k:52s} {us:8.1f} us  {100 * v / traced:5.1f} %")
    return out


if __name__ == "__main__":
    sys.exit(main())
