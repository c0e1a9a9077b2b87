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
- the dense layers alone (`jnp.dot` at the update's shapes) and XLA's dot rate.

    python benchmarks/update_profile.py [--batch 1024] [--scan 200]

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
    args = ap.parse_args(argv)
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    import jax
    import jax.numpy as jnp

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from train_throughput import _flops, _random_transitions, dot_rates

    import mixreplay.agent.ddpg as ddpg
    from mixreplay.data.replay import buffer_from_transitions, buffer_sample
    from mixreplay.env.core import EnvParams

    try:
        from mixreplay.rng import fast_key
    except ImportError:  # before issue 13
        fast_key = None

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
    if fast_key is not None:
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
    for k, v in us.items():
        print(f"{k:58s} {v:9.1f} us")
    for k in ("sampling_us", "noise_us", "networks_us"):
        print(f"{k:58s} {res[k]:9.1f} us")
    for k, v in res.items():
        if k.startswith(("gflops", "dot_", "numpy_")):
            print(f"{k:58s} {v:9.1f}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
