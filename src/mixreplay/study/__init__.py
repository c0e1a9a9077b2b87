"""The demonstration-ratio study: every stage of a run, and the module that does it.

`mixreplay study` (`cli`) runs the stages below in order, each reusing what the run
folder already holds; `mixreplay explore` runs ObstacleNav's self-exploration stage
alone (`mixreplay.tasks.obstacle_nav.self_exploration`), `mixreplay report` the last one
(`report`). The study runs on any task (`mixreplay.tasks`); what a set-up stage is made
of on ObstacleNav is `tasks.obstacle_nav.stages`, on any other task `task_stages`.

1. Settings: `config` (`StudyConfig`, its presets and TOML files) and `variants`
   (named variants of one study along an axis besides p).
2. Checks before anything runs: `preflight` (inputs and output folder), `provenance`
   (the code and machine that made a run folder, checked when it is reused).
3. Set-up stages, `setup_stages`, recorded in the run folder's stages/ (the records:
   `stage_records`):
   - the self-exploration dataset (`stage_exploration`, which trains an agent online
     through `tasks.obstacle_nav.self_exploration.run_explore`, or `task_exploration`),
   - the demonstrations (`stage_demos`: a given dataset, or a demonstrator's from
     `mixreplay.demos`),
   - the fixed evaluation layouts with the hard-disk oracle's and the physics
     planner's answer for each (`stage_eval_layouts`),
   - the mixed buffers, one per ratio p and data seed (`stage_mixing`, with
     `mixreplay.data.mixing`).
   `setup_process` runs the stages that do not need the self-exploration in a second
   process while it trains.
4. The sweep: `runner` (`run_study`) makes one `CellJob` per (p, seed) and hands them
   to a backend, `backends` (`make_backend`: pinned local processes in
   `backends.pinned_workers`, or Ray tasks in `backends.ray_cluster`).
5. One cell, `cell.train_cell`: the learner trained on its mixed buffer by the one
   training loop (`training_loop`), in chunks saved as it goes so an interrupted cell
   resumes (`resumable_chunks`), evaluated every eval_every episodes on the fixed
   layouts (`evaluate`, whose results `metrics` turns into success rates and steps);
   `progress` shows the sweep. An ObstacleNav cell also keeps its evaluation episodes
   replayed and classified (`tasks.obstacle_nav.episodes`).
6. Where everything is written: `run_folder` (the layout of a run folder, its records,
   reading the cells' results back).
7. The report, `report`: the results collected (`report.loading`), summarised
   (`report.statistics`), the paper's claims tested (`report.claims`, across variants
   `report.variant_claims`), tables, figures and report.md written (`report.tables`,
   `report.figures`, `report.writing`); on ObstacleNav with the episodes section
   (`tasks.obstacle_nav.episodes_report`).
"""
