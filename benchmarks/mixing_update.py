"""The learner update under each mixing, side by side on one pinned core.

Every figure is microseconds per update, the best of a few timed runs of `--scan`
updates inside one jitted `lax.scan` (XLA on one thread, the process pinned to the
first allowed core, CPU time), at `--batch`:

- buffer: the paper's mixed buffer (`--buffer` slots), uniform indices + `ddpg.update`;
- batch-exact: round(p x batch) from the demonstrations, the rest from
  self-exploration (`replay.sample_two_sources`, p = 0.5);
- priority: `data.priority` over the union of `--demos` + `--self` transitions
  (cumulative sum + binary search, importance weights, the weighted update, the
  priority write-back);
- priority bookkeeping alone: the draw and the write-back without the update;
- flashbax (if installed): the same prioritised update with flashbax's prioritised
  item buffer (its sum-tree, CPU functions) holding the same union.

    python benchmarks/mixing_update.py [--batch 1024] [--scan 100] [--rounds 7]

Last line: one JSON object with every figure and priority's rate relative to buffer's.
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
    """Every case compiled first, then timed round-robin `rounds` times (best kept), in
    process CPU time (XLA runs on one thread)."""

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


def _flashbax_case(timer: _Timer, union, state, cfg, prio_cfg, b: int) -> bool:
    """Add the flashbax case; False if flashbax is not installed."""
    try:
        import flashbax
    except ImportError:
        return False
    import jax
    import jax.numpy as jnp

    import mixreplay.agent.ddpg as ddpg
    from mixreplay.data.transition import SOURCE_DEMO

    n = int(union.reward.shape[0])
    fbx = flashbax.make_prioritised_item_buffer(
        max_length=n, min_length=1, sample_batch_size=b, add_sequences=True,
        add_batches=False, priority_exponent=prio_cfg.alpha, device="cpu")
    first = jax.tree.map(lambda a: a[0], union)
    fstate = jax.jit(lambda: fbx.add(fbx.init(first), union))()

    def body(carry, k):
        learner, fs = carry
        ks, ku = jax.random.split(k)
        sample = fbx.sample(fs, ks)
        w = jnp.power(n * sample.probabilities, -prio_cfg.beta)
        w = w / jnp.max(w)
        learner, metrics = ddpg.update(learner, sample.experience, ku, w)
        is_demo = (sample.experience.source == SOURCE_DEMO).astype(jnp.float32)
        pr = metrics["td_abs"] + prio_cfg.eps + prio_cfg.eps_demo * is_demo
        return learner, fbx.set_priorities(fs, sample.indices, pr)

    timer.add("flashbax prioritised item buffer", body, (state, fstate))
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--buffer", type=int, default=100_000, help="slots of the mixed buffer")
    ap.add_argument("--demos", type=int, default=100_000, help="demonstration transitions")
    ap.add_argument("--self", type=int, default=100_000, dest="self_",
                    help="self-exploration transitions")
    ap.add_argument("--scan", type=int, default=100, help="updates per jitted call")
    ap.add_argument("--rounds", type=int, default=7, help="timed calls per case (best kept)")
    args = ap.parse_args(argv)
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    import jax
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from train_throughput import _random_transitions

    import mixreplay.agent.ddpg as ddpg
    from mixreplay.data.priority import (
        PriorityConfig,
        priority_init,
        priority_sample,
        priority_update,
        union_transitions,
    )
    from mixreplay.data.replay import buffer_from_transitions, buffer_sample, sample_two_sources
    from mixreplay.data.transition import SOURCE_DEMO
    from mixreplay.env.core import EnvParams

    b = args.batch
    obs_dim = EnvParams().obs_dim
    cfg = ddpg.LearnerConfig(batch_size=b)
    prio_cfg = PriorityConfig()
    mixed = buffer_from_transitions(_random_transitions(args.buffer, obs_dim, 0))
    demos = _random_transitions(args.demos, obs_dim, 1)
    own = _random_transitions(args.self_, obs_dim, 2)
    demo_buf, self_buf = buffer_from_transitions(demos), buffer_from_transitions(own)
    union = buffer_from_transitions(union_transitions(demos, own)).data
    state = ddpg.init_learner(jax.random.PRNGKey(0), obs_dim, cfg)
    prio = priority_init(int(union.reward.shape[0]))

    def buffer(learner, k):
        ks, ku = jax.random.split(k)
        return ddpg.update(learner, buffer_sample(ks, mixed, b), ku)[0]

    def batch_exact(learner, k):
        ks, ku = jax.random.split(k)
        batch = sample_two_sources(ks, self_buf, demo_buf, 0.5, b, "exact")
        return ddpg.update(learner, batch, ku)[0]

    def priority(carry, k):
        learner, pr = carry
        ks, ku = jax.random.split(k)
        idx, w = priority_sample(ks, pr, b, prio_cfg.beta)
        batch = jax.tree.map(lambda a: a[idx], union)
        learner, metrics = ddpg.update(learner, batch, ku, w)
        pr = priority_update(pr, idx, metrics["td_abs"], batch.source == SOURCE_DEMO, prio_cfg)
        return learner, pr

    def bookkeeping(pr, k):
        ks, kt = jax.random.split(k)
        idx, w = priority_sample(ks, pr, b, prio_cfg.beta)
        td = jax.random.uniform(kt, (b,)) * w
        return priority_update(pr, idx, td, union.source[idx] == SOURCE_DEMO, prio_cfg)

    timer = _Timer(args.scan)
    timer.add("buffer", buffer, state)
    timer.add("batch-exact", batch_exact, state)
    timer.add("priority", priority, (state, prio))
    timer.add("priority bookkeeping alone", bookkeeping, prio)
    has_flashbax = _flashbax_case(timer, union, state, cfg, prio_cfg, b)
    us = timer.run(args.rounds)

    print(f"batch {b}, mixed buffer {args.buffer:,} slots, union {args.demos:,} + "
          f"{args.self_:,} transitions, {args.scan} updates per call, best of {args.rounds}; "
          f"jax {jax.__version__}, one core")
    for name, t in us.items():
        print(f"  {name:36s} {t:9.1f} us/update  {1e6 / t:8.0f} updates/s  "
              f"({us['buffer'] / t:5.1%} of buffer's rate)")
    if not has_flashbax:
        print("  flashbax: not installed (pip install flashbax, or the bench extra)")
    rel = us["buffer"] / us["priority"]
    print(f"priority runs at {rel:.1%} of buffer's update rate (target: at least 70%)")
    record = {"benchmark": "mixing_update", "batch": b, "buffer": args.buffer,
              "union": args.demos + args.self_, "jax": jax.__version__,
              "us_per_update": {k: float(np.round(v, 2)) for k, v in us.items()},
              "priority_rate_vs_buffer": float(np.round(rel, 4)),
              "flashbax": has_flashbax}
    if has_flashbax:
        record["priority_rate_vs_flashbax"] = float(np.round(
            us["flashbax prioritised item buffer"] / us["priority"], 4))
    print(json.dumps(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
