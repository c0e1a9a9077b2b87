"""The package layering of mixreplay, read from the source with `ast` (nothing imported).

- `mixreplay.study`, `mixreplay.agent` and `mixreplay.data` run on any task: none of
  their modules imports `mixreplay.env` (ObstacleNav's environment), at module level or
  inside a function; what is ObstacleNav's lives in `mixreplay.tasks.obstacle_nav`.
- `mixreplay.tasks` uses only public names of `mixreplay.study` (no `_private` name).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "mixreplay"
TASK_FREE = ("study", "agent", "data")


def _module_name(path: Path, src: Path) -> str:
    """The dotted name of the module at `path` (a package: its __init__'s package)."""
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolved(path: Path, node: ast.ImportFrom, src: Path) -> str:
    """The absolute module a `from ... import` names (relative ones resolved)."""
    if not node.level:
        return node.module or ""
    package = _module_name(path, src).split(".")
    if path.name != "__init__.py":
        package.pop()  # a module's relative imports start from its package
    base = package[: len(package) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(path: Path, src: Path) -> list[tuple[int, str, list[str]]]:
    """Every import of the module at `path`, anywhere in it (module level or inside a
    function): (line, module, names), `from M import a, b` giving (M, [a, b]) and
    `import M` giving (M, [])."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            found.append((node.lineno, _resolved(path, node, src),
                          [alias.name for alias in node.names]))
    return sorted(found)


def _is_within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _modules(*under: str) -> list[Path]:
    return sorted(p for u in under for p in (PACKAGE / u).rglob("*.py"))


def env_imports(paths: list[Path], src: Path = SRC) -> list[str]:
    """`file:line: imports module` for each import of mixreplay.env in `paths`
    (`from mixreplay import env` included)."""
    found = []
    for p in paths:
        for line, module, names in _imports(p, src):
            if _is_within(module, "mixreplay.env") or any(
                    _is_within(f"{module}.{n}", "mixreplay.env") for n in names):
                found.append(f"{p.relative_to(src)}:{line}: imports {module} {names}")
    return found


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_study_imports(paths: list[Path], src: Path = SRC) -> list[str]:
    """`file:line: imports module.name` for each private name of mixreplay.study
    imported in `paths` (`from mixreplay.study.X import _name`, a `_module`)."""
    found = []
    for p in paths:
        for line, module, names in _imports(p, src):
            if not _is_within(module, "mixreplay.study"):
                continue
            private = [n for n in names if _private(n)]
            if any(_private(s) for s in module.split(".")):
                private = private or ["*" if names else ""]
            found += [f"{p.relative_to(src)}:{line}: imports {module}"
                      + (f".{n}" if n else "") for n in private]
    return found


@pytest.mark.parametrize("package", TASK_FREE)
def test_task_free_packages_do_not_import_the_environment(package):
    """study/, agent/ and data/ run on any task: ObstacleNav's environment is imported
    only by `mixreplay.tasks.obstacle_nav` (and env/, demos/, the CLI)."""
    found = env_imports(_modules(package))
    assert not found, "\n".join(found)


def test_tasks_use_only_public_names_of_the_study():
    found = private_study_imports(_modules("tasks"))
    assert not found, "\n".join(found)


def test_the_checks_find_what_they_look_for(tmp_path):
    """Each form of import the checks reject is found (absolute, relative, the package
    itself, inside a function), with its file and line; public names pass."""
    src = tmp_path / "src"
    report = src / "mixreplay" / "study" / "report"
    report.mkdir(parents=True)
    path = report / "x.py"
    path.write_text(
        "import mixreplay.env.core\n"
        "from mixreplay import env\n"
        "from ...env.render import draw_scene\n"
        "def f():\n"
        "    from mixreplay.env.core import EnvParams\n"
        "from mixreplay.environment_notes import text\n"
        "from mixreplay.study.run_folder import stage_path, _hidden\n"
        "from ..setup_stages import _record, __version__\n"
        "from mixreplay.study._internal import thing\n"
        "from mixreplay.study import report\n"
    )
    assert env_imports([path], src) == [
        "mixreplay/study/report/x.py:1: imports mixreplay.env.core []",
        "mixreplay/study/report/x.py:2: imports mixreplay ['env']",
        "mixreplay/study/report/x.py:3: imports mixreplay.env.render ['draw_scene']",
        "mixreplay/study/report/x.py:5: imports mixreplay.env.core ['EnvParams']",
    ]
    assert private_study_imports([path], src) == [
        "mixreplay/study/report/x.py:7: imports mixreplay.study.run_folder._hidden",
        "mixreplay/study/report/x.py:8: imports mixreplay.study.setup_stages._record",
        "mixreplay/study/report/x.py:9: imports mixreplay.study._internal.*",
    ]
