"""get_task: ids to tasks, and every refusal before anything runs."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from _require import require_import

from mixreplay.env.core import EnvParams
from mixreplay.errors import MixreplayError
from mixreplay.tasks.gymnasium_task import GymnasiumTask
from mixreplay.tasks.obstacle_nav import ObstacleNavTask
from mixreplay.tasks.registry import TASKS, close_task_ids, get_task
from mixreplay.tasks.spec import SuccessRule, TaskError

require_import("Box2D", "needs Box2D (pip install -e '.[box2d]')")
require_import("gymnasium_robotics", "needs Gymnasium-Robotics (pip install -e '.[robotics]')")


def test_obstacle_nav_ids():
    for task_id in ("ObstacleNav-v0", "mixreplay/ObstacleNav-v0"):
        task = get_task(task_id)
        assert task == ObstacleNavTask()
        assert task.spec.kind == "jax"
    assert get_task("ObstacleNav-v0", max_steps=40) == ObstacleNavTask(EnvParams(max_steps=40))
    with pytest.raises(TaskError, match="success rule is fixed"):
        get_task("ObstacleNav-v0", success="terminated")
    assert {"gymnax/MountainCarContinuous-v0", "gymnax/Pendulum-v1"} <= set(TASKS)


def test_gymnasium_ids():
    task = get_task("LunarLanderContinuous-v3")
    assert task == GymnasiumTask("LunarLanderContinuous-v3")
    task = get_task("PointMaze_UMaze-v3", success="info:success", max_steps=50)
    assert task == GymnasiumTask("PointMaze_UMaze-v3", SuccessRule("info", "success"), 50)
    assert task.spec.max_steps == 50
    assert get_task("CarRacing-v3", success="terminated+return>=900").spec.success == \
        SuccessRule("terminated-return-at-least", threshold=900.0)


def test_unknown_id_names_close_matches():
    with pytest.raises(TaskError, match=r"unknown task 'LunarLanderContinous-v3'.*close: "
                                        r"LunarLanderContinuous-v3"):
        get_task("LunarLanderContinous-v3")
    with pytest.raises(TaskError, match="close: PointMaze_UMaze-v3"):
        get_task("PointMaze_Umaze-v3")
    assert "ObstacleNav-v0" in close_task_ids("ObstacleNav-v1")
    with pytest.raises(MixreplayError):
        get_task("NoSuchThing-v0")


def test_refusals_before_anything_runs():
    with pytest.raises(TaskError, match=r"--success info:KEY \| terminated"):
        get_task("CarRacing-v3")
    with pytest.raises(TaskError, match="Box actions"):
        get_task("CartPole-v1")
    with pytest.raises(TaskError, match=r"--success: success rule 'reward>3'"):
        get_task("Pendulum-v1", success="reward>3")
    with pytest.raises(TaskError, match="max_steps"):
        get_task("Pendulum-v1", max_steps=0)
    assert issubclass(TaskError, ValueError) and issubclass(TaskError, MixreplayError)


def _run_without(module: str, code: str, cwd) -> subprocess.CompletedProcess:
    """`code` in a fresh interpreter in which `import module` fails (in `cwd`: MuJoCo
    writes its warnings to MUJOCO_LOG.TXT in the working directory)."""
    script = f"import sys\nsys.modules[{module!r}] = None\n" + textwrap.dedent(code)
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_missing_box2d_names_the_extra(tmp_path):
    out = _run_without("Box2D", """
        from mixreplay.tasks.registry import get_task
        from mixreplay.tasks.spec import TaskError
        try:
            get_task("LunarLanderContinuous-v3")
        except TaskError as e:
            print("ERR", e)
    """, tmp_path)
    assert out.returncode == 0, out.stderr
    assert "ERR task 'LunarLanderContinuous-v3' needs a dependency" in out.stdout
    assert "pip install 'mixreplay[box2d]'" in out.stdout


@pytest.mark.parametrize("module", ["gymnasium_robotics", "mujoco"])
def test_missing_robotics_names_the_extra(module, tmp_path):
    out = _run_without(module, """
        from mixreplay.tasks.registry import get_task
        from mixreplay.tasks.spec import TaskError
        for task_id in ("PointMaze_UMaze-v3", "AntMaze_UMaze-v5", "HalfCheetah-v5"):
            try:
                get_task(task_id, success="return>=1000")
            except TaskError as e:
                print("ERR", e)
    """, tmp_path)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("ERR")]
    # gymnasium's own MuJoCo tasks need MuJoCo only
    assert len(lines) == (2 if module == "gymnasium_robotics" else 3)
    assert all("pip install 'mixreplay[robotics]'" in ln for ln in lines)
