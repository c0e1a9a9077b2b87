"""ObstacleNav, the paper's world, as one task among the others.

- `task`: `ObstacleNavTask`, the JAX-native task on `mixreplay.env.core`'s physics,
  `as_task` and `TASK_ID`; `EnvParams` (the environment's numbers) is re-exported here
  for the layers above, which name ObstacleNav through this package;
- `datasets`: ObstacleNav's Minari dataset format (`write_transitions`, `EpisodeWriter`,
  `load_transitions`, `dataset_metadata`), its environment parameters recorded and checked;
- `stages`: the study's set-up stages on ObstacleNav (self-exploration, the scripted
  demonstrators' recordings, the evaluation layouts with the oracle's and the physics
  planner's answers);
- `self_exploration`: the `mixreplay explore` command (`run_explore`);
- `episodes`: the evaluation episodes replayed exactly as the evaluation ran them, each
  failure classified (`classify`), the cells' episode files and the physics planner's
  certificates of the evaluation layouts;
- `episodes_cli`: the `mixreplay episodes` command (draw or play a cell's episodes);
- `episodes_report`: the report's episodes section (outcomes per p, the gallery);
- `episode_figures`: the gallery's tiles, PNGs and GIFs.

The environment itself (physics, hard-disk oracle, physics planner, rendering, the
Gymnasium wrapper) lives in `mixreplay.env`; its demonstrators in `mixreplay.demos`.
"""

from mixreplay.env.core import EnvParams
from mixreplay.tasks.obstacle_nav.task import TASK_ID, ObstacleNavTask, as_task

__all__ = ["TASK_ID", "EnvParams", "ObstacleNavTask", "as_task"]
