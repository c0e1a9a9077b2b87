"""The tasks the study runs on: what a task is, and where to add one.

- `spec`: `TaskSpec`, what the study needs of a task (spaces, episode limit, success
  rule), `SuccessRule` (with the CLI's form, `SuccessRule.parse`) and `TaskError`;
- `registry`: `get_task(task_id, success=, max_steps=)`, the one way from an id to a
  task; `registry.TASKS` names the JAX-native tasks;
- `jax_task`: JAX-native tasks (reset and step inside the jitted run); `obstacle_nav`:
  the paper's task, a package with what is ObstacleNav's beyond its environment
  (`mixreplay.env`): the task, its dataset format, its set-up stages in a study and its
  self-exploration command;
- `gymnasium_task`: any registered Gymnasium id with a Box action space (the host kind:
  the environment steps in Python), its evaluation and training episodes, and
  `flatten_obs`, the observation flattening the Minari loader shares.

Adding a task: a Gymnasium environment needs nothing here once it is registered (give
its success rule with `--success`, or add it to `gymnasium_task.KNOWN_SUCCESS`); a
JAX-native one is a `JaxTask` subclass named in `registry.TASKS`, in a module of this
package (or a package, as `obstacle_nav`, when the task brings more than its class).
"""
