"""The tasks the study runs on: what a task is, and where to add one.

- `spec`: `TaskSpec`, what the study needs of a task (spaces, episode limit, success);
- `jax_task`: JAX-native tasks (reset and step inside the jitted run);
- `obstacle_nav`: the paper's task.
"""
