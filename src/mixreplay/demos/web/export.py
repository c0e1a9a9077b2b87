"""Export the finished episodes of the collection database as a Minari dataset.

The dataset is the one `mixreplay record` writes (source `human`, the operators, the
environment parameters, one episode per finished and not discarded game, with the same
per-episode metadata) and is written with the same `EpisodeWriter`, so
`mixreplay study --demos ID` reads it as is.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import sqlalchemy as sa

from mixreplay.demos.web import db
from mixreplay.demos.web.game import params_digest
from mixreplay.env.core import EnvParams
from mixreplay.tasks.obstacle_nav.datasets import DatasetError, EpisodeWriter, dataset_path


def finished_episodes(engine: sa.Engine, operators: Sequence[str] | None = None):
    """Rows of finished episodes (with the operator's name), oldest first."""
    e, o = db.episodes, db.operators
    query = (sa.select(e, o.c.name.label("operator"), o.c.sequence_seed)
             .join(o, o.c.id == e.c.operator_id)
             .where(e.c.status == "finished").order_by(e.c.finished_at, e.c.id))
    if operators:
        query = query.where(o.c.name.in_(list(operators)))
    with engine.connect() as conn:
        return list(conn.execute(query))


def export_demos(engine: sa.Engine, dataset_id: str, *, data_dir: str | Path,
                 operators: Sequence[str] | None = None,
                 params: EnvParams | None = None) -> dict:
    """Write every finished episode (of `operators`, if given) into a new dataset."""
    params = params if params is not None else EnvParams()
    path = dataset_path(dataset_id, data_dir)
    if path.exists():
        raise DatasetError(f"{path}: dataset {dataset_id} exists; export into a new id")
    rows = finished_episodes(engine, operators)
    if operators:
        known = {r.operator for r in rows}
        missing = [n for n in operators if n not in known]
        if missing:
            raise DatasetError(f"--operator: no finished episodes of {missing}")
    if not rows:
        raise DatasetError("the database holds no finished episodes to export")
    digest = params_digest(params)
    wrong = sorted({r.params_digest for r in rows} - {digest})
    if wrong:
        raise DatasetError(f"episodes.params_digest: some episodes were played with other "
                           f"environment parameters ({wrong[0][:12]}...) than these")
    obs_dim = params.obs_dim
    by_operator: dict[str, list] = {}
    for r in rows:
        by_operator.setdefault(r.operator, []).append(r)
    for name, eps in by_operator.items():  # one writer per operator names each in `operators`
        with EpisodeWriter(dataset_id, source="human", data_dir=data_dir, env_params=params,
                           metadata={"operator": name, "collected_with": "mixreplay serve"}
                           ) as writer:
            batch = []
            for r in eps:
                t = int(r.steps)
                batch.append((
                    db.from_blob(r.obs, "float32", (t + 1, obs_dim)),
                    db.from_blob(r.actions, "float32", (t, 5)),
                    db.from_blob(r.rewards, "float32", (t,)),
                    db.from_blob(r.terminations, "bool", (t,)),
                    db.from_blob(r.truncations, "bool", (t,)),
                    {"operator": name, "layout_seed": int(r.layout_seed),
                     "layout_index": int(r.layout_index), "success": bool(r.success),
                     "steps": t, "fps": float(r.fps), "db_episode": int(r.id),
                     "layout_sequence_seed": int(r.sequence_seed), "keys": r.keys,
                     "recorded_at": time.strftime("%Y-%m-%dT%H:%M:%S%z",
                                                  time.localtime(r.finished_at))},
                ))
            writer.add_episodes(batch)
    return {"dataset": dataset_id, "path": str(path), "episodes": len(rows),
            "transitions": sum(int(r.steps) for r in rows), "operators": list(by_operator)}
