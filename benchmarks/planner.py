"""Physics planner: speed, completeness against every other policy, solvable fractions.

On the study's 100 evaluation layouts and on --count (default 2,000) layouts of the
demonstrator's sequence (seed 0), side by side in one run (last line JSON):

* planner speed: layouts/s after a warm-up call of the same shape (wall and CPU time);
* misses: layouts where a competing policy reached the goal and the planner found
  nothing (goal 0), and where it needed fewer steps than the planner: the straight
  full-force binary push toward the goal, the scripted path follower
  (`demos/demonstrators/path_follower.py`) with its default imperfections, and the same
  follower without them (reaction delay 0, slip 0) = the hard-disk oracle's path
  followed as well as binary keys can;
* solvable fraction: planner-solved under the physics vs the hard-disk oracle
  (a collision-free path exists; and its step bound fits in max_steps);
* bound gap: mean (found steps - lower bound) for the proven bound and for the
  free-flight bound, and how often either exceeds the found steps (must be 0).

And the demonstrators writing --demos transitions (default 100,000; 0 skips) into a
fresh dataset with 2 planning workers, after a warm-up batch (compilation not counted):
the expert (`--demonstrator expert`) next to the path follower (`--demonstrator path`),
with success, mean steps and wall clock.

    python benchmarks/planner.py [--count 2000] [--beam 64] [--demos 100000]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import mixreplay  # noqa: F401  (registers the environment)
from mixreplay.demos.demonstrators.path_follower import DemoSettings, play_layout_seeds
from mixreplay.demos.keyboard import layout_seeds
from mixreplay.env import hard_disk_oracle, physics_planner
from mixreplay.env.core import EnvParams
from mixreplay.study.evaluate import eval_layout_seeds


def evaluate_set(name: str, seeds: np.ndarray, params: EnvParams,
                 settings: physics_planner.PlannerSettings) -> dict:
    n = len(seeds)
    physics_planner.plan_physics(seeds, params, settings)  # warm-up: same shapes, compiled
    c0, t0 = time.process_time(), time.perf_counter()
    plan = physics_planner.plan_physics(seeds, params, settings)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    states = physics_planner.layout_states(seeds, params)
    ok, replay_steps = physics_planner.replay(states, plan.actions, params)
    certified = bool(np.all(ok[plan.solved]) and np.all(replay_steps[plan.solved]
                                                          == plan.steps[plan.solved]))
    hard = hard_disk_oracle.plan_seeds(seeds, params)
    hard_path = np.array([p.solvable for p in hard])
    hard_fits = np.array([p.solvable and 1 <= p.min_steps <= params.max_steps for p in hard])

    competitors = {}
    push_ok, push_steps = physics_planner.straight_push(states, params)
    competitors["straight_push"] = (push_ok, push_steps)
    for label, demo in (("scripted_default", DemoSettings()),
                        ("path_follower_clean", DemoSettings(reaction_delay=0, slip=0.0))):
        eps = play_layout_seeds(seeds, demo, params)
        competitors[label] = (np.array([e.info["success"] for e in eps]),
                              np.array([e.info["steps"] for e in eps]))
    s = plan.solved
    out = {
        "layouts": n,
        "plan_wall_s": round(wall, 2),
        "plan_cpu_s": round(cpu, 2),
        "layouts_per_s_wall": round(n / wall, 1),
        "layouts_per_s_cpu": round(n / cpu, 1),
        "certificates_replay": certified,
        "solved_physics": int(s.sum()),
        "solvable_hard_disk_path": int(hard_path.sum()),
        "solvable_hard_disk_fits_max_steps": int(hard_fits.sum()),
        "solved_not_hard_disk": int((s & ~hard_path).sum()),
        "hard_disk_not_solved": int((hard_path & ~s).sum()),
        "mean_steps": round(float(plan.steps[s].mean()), 3) if s.any() else None,
        "mean_gap_lower_bound": round(float((plan.steps - plan.lower_bound)[s].mean()), 3),
        "mean_gap_free_flight": round(float((plan.steps - plan.free_flight_bound)[s].mean()), 3),
        "lower_bound_above_steps": int((plan.lower_bound > plan.steps)[s].sum()),
        "free_flight_above_steps": int((plan.free_flight_bound > plan.steps)[s].sum()),
        "mean_lower_bound": round(float(plan.lower_bound.mean()), 3),
        "mean_free_flight_bound": round(float(plan.free_flight_bound.mean()), 3),
    }
    for label, (c_ok, c_steps) in competitors.items():
        out[f"{label}_success"] = int(c_ok.sum())
        out[f"{label}_missed_by_planner"] = int((c_ok & ~s).sum())
        out[f"{label}_faster_than_planner"] = int((c_ok & s & (c_steps < plan.steps)).sum())
        both = c_ok & s
        out[f"{label}_mean_steps_on_shared"] = round(float(c_steps[both].mean()), 3)
        out[f"planner_mean_steps_on_{label}_shared"] = round(float(plan.steps[both].mean()), 3)
    print(f"{name}: " + ", ".join(f"{k}={v}" for k, v in out.items()), flush=True)
    return out


def bench_demos(kind: str, count: int, root: str) -> dict:
    from mixreplay.demos.demonstrators import expert, path_follower
    from mixreplay.tasks.obstacle_nav.datasets import EpisodeWriter, load_transitions

    play = expert.generate if kind == "expert" else path_follower.generate
    params = EnvParams()
    with EpisodeWriter(f"bench/warm-{kind}-v0", source="scripted", data_dir=root,
                       durable=False) as w:
        play(w, 1, 0, DemoSettings(), params, batch=256)
    import threading

    import psutil

    me, child_cpu, stop = psutil.Process(), {}, threading.Event()

    def sample() -> None:  # CPU seconds of the planning workers, last seen alive
        while not stop.wait(0.25):
            for c in me.children(recursive=True):
                try:
                    t = c.cpu_times()
                    first = child_cpu.get(c.pid, (t.user + t.system,))[0]
                    child_cpu[c.pid] = (first, t.user + t.system)
                except psutil.Error:
                    pass

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    c0, t0 = time.process_time(), time.perf_counter()
    with EpisodeWriter(f"bench/{kind}-v0", source="scripted", data_dir=root,
                       durable=False) as w:
        play(w, count, 0, DemoSettings(), params, batch=256, workers=2)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    stop.set()
    sampler.join()
    eps = load_transitions(f"bench/{kind}-v0", data_dir=root)[1]["episodes"]
    ok = np.array([e["success"] for e in eps])
    steps = np.array([e["steps"] for e in eps])
    workers_cpu = sum(last - first for first, last in child_cpu.values())
    out = {"seconds": round(wall, 1), "cpu_main_s": round(cpu, 1),
           "cpu_workers_s": round(workers_cpu, 1), "transitions": int(steps.sum()),
           "episodes": len(eps),
           "success": round(float(ok.mean()), 4), "mean_steps_success": round(
               float(steps[ok].mean()), 3), "load_avg_1m": round(os.getloadavg()[0], 2)}
    print(f"demos {kind}: {out}", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=2000)
    parser.add_argument("--beam", type=int, default=physics_planner.PlannerSettings().beam)
    parser.add_argument("--detour-weight", type=float,
                        default=physics_planner.PlannerSettings().detour_weight)
    parser.add_argument("--demos", type=int, default=100_000)
    args = parser.parse_args()
    params = EnvParams()
    settings = physics_planner.PlannerSettings(beam=args.beam, detour_weight=args.detour_weight)
    out: dict = {"cpus": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2),
                 "beam": settings.beam, "detour_weight": settings.detour_weight}
    eval_seeds = eval_layout_seeds(100)
    out["eval100"] = evaluate_set("eval100", eval_seeds, params, settings)
    out[f"demo{args.count}"] = evaluate_set(f"demo{args.count}", layout_seeds(0, 0, args.count),
                                            params, settings)
    if args.demos > 0:
        import tempfile

        with tempfile.TemporaryDirectory() as root:
            for kind in ("expert", "path"):
                out[f"demos_{kind}"] = bench_demos(kind, args.demos, root)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
