"""Demonstration and dataset throughput, side by side in one run (last line JSON).

1. `mixreplay demos` path: scripted demonstrator writing --count transitions (default
   100,000) into a fresh dataset, with the oracle planning in-process, in 1 and in 2
   worker processes (after one warm-up batch, so the jit compilation is not counted;
   the first run of the command pays it once);
2. writing 100,000 self-exploration-like transitions (25-step episodes): our
   `write_transitions` (arrow, the default; and hdf5) against the peer,
   `minari.create_dataset_from_buffers` (Minari's own writer, hdf5);
3. loading them back: our `load_transitions` against `minari.load_dataset` +
   iterating every episode.

    python benchmarks/demos_throughput.py [--count 100000]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import warnings

import numpy as np

import mixreplay  # noqa: F401  (registers the environment)
from mixreplay.data.transition import Transition
from mixreplay.demos.demonstrators.path_follower import DemoSettings, generate
from mixreplay.env.core import EnvParams
from mixreplay.tasks.obstacle_nav.datasets import EpisodeWriter, load_transitions, write_transitions


def bench_demos(count: int, workers: int, root: str) -> dict:
    params = EnvParams()
    t0 = time.perf_counter()
    with EpisodeWriter(f"bench/scripted-w{workers}-v0", source="scripted", data_dir=root,
                       durable=False) as w:
        generate(w, count, 0, DemoSettings(), params, batch=256, workers=workers)
        n = w.num_steps
    dt = time.perf_counter() - t0
    return {"seconds": round(dt, 2), "transitions": n, "per_s": round(n / dt)}


def fake(n: int, d: int = 22) -> Transition:
    rng = np.random.default_rng(0)
    steps = 25
    eps = n // steps
    obs = rng.normal(size=(eps, steps + 1, d)).astype(np.float32)
    trunc = np.zeros((eps, steps), bool)
    trunc[:, -1] = True
    return Transition(
        obs=obs[:, :-1].reshape(-1, d), action=rng.uniform(size=(n, 5)).astype(np.float32),
        reward=-rng.uniform(size=n).astype(np.float32), next_obs=obs[:, 1:].reshape(-1, d),
        terminated=np.zeros(n, bool), truncated=trunc.reshape(-1), source=np.zeros(n, np.int8),
    )


def bench_minari_write(tr: Transition, root: str) -> float:
    import minari
    from minari.data_collector import EpisodeBuffer

    os.environ["MINARI_DATASETS_PATH"] = root
    steps = 25
    buffers = []
    for e in range(tr.size // steps):
        s = slice(e * steps, (e + 1) * steps)
        obs = np.concatenate([tr.obs[s], tr.next_obs[s][-1:]])
        buffers.append(EpisodeBuffer(observations=obs, actions=tr.action[s],
                                     rewards=tr.reward[s], terminations=tr.terminated[s],
                                     truncations=tr.truncated[s], infos={}))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers("bench/minari-v0", buffers,
                                           env="mixreplay/ObstacleNav-v0")
    return time.perf_counter() - t0


def bench_minari_read(root: str, dataset_id: str) -> float:
    import minari

    os.environ["MINARI_DATASETS_PATH"] = root
    t0 = time.perf_counter()
    ds = minari.load_dataset(dataset_id)
    n = sum(len(ep.rewards) for ep in ds.iterate_episodes())
    assert n == ds.total_steps
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100_000)
    args = parser.parse_args()
    out: dict = {"cpus": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory() as root:
        t0 = time.perf_counter()
        with EpisodeWriter("bench/warmup-v0", source="scripted", data_dir=root) as w:
            generate(w, 1, 0, DemoSettings(), EnvParams(), batch=256)
        out["demos_compile_s"] = round(time.perf_counter() - t0, 2)
        for workers in (0, 1, 2):
            out[f"demos_workers{workers}"] = bench_demos(args.count, workers, root)
            print(f"demos, {workers} planning workers:", out[f"demos_workers{workers}"],
                  flush=True)
        tr = fake(100_000)
        for fmt in ("arrow", "hdf5"):
            t0 = time.perf_counter()
            write_transitions(f"bench/ours-{fmt}-v0", tr, source="self-exploration",
                              data_dir=root, data_format=fmt)
            out[f"write_ours_{fmt}_s"] = round(time.perf_counter() - t0, 2)
            t0 = time.perf_counter()
            load_transitions(f"bench/ours-{fmt}-v0", data_dir=root)
            out[f"load_ours_{fmt}_s"] = round(time.perf_counter() - t0, 2)
            print(f"ours {fmt}: write {out[f'write_ours_{fmt}_s']} s, "
                  f"load {out[f'load_ours_{fmt}_s']} s", flush=True)
        out["write_minari_hdf5_s"] = round(bench_minari_write(tr, root), 2)
        out["read_minari_hdf5_s"] = round(bench_minari_read(root, "bench/minari-v0"), 2)
        out["read_minari_of_ours_arrow_s"] = round(bench_minari_read(root, "bench/ours-arrow-v0"),
                                                   2)
        print(f"minari: write {out['write_minari_hdf5_s']} s, read {out['read_minari_hdf5_s']} s,"
              f" reading our arrow dataset {out['read_minari_of_ours_arrow_s']} s", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
