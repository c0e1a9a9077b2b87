"""Every process of a study shares one persistent compilation cache (jax's variables):
the caller's folder, else a default one; every program cached unless the caller says
otherwise; the Ray backend passes a chosen folder on, not this machine's default."""

import os

from mixreplay.study.backends.pinned_workers import compile_cache_env, default_compile_cache_dir
from mixreplay.study.backends.ray_cluster import worker_env


def test_default_folder_and_thresholds():
    env = compile_cache_env({})
    assert env == {"JAX_COMPILATION_CACHE_DIR": os.path.join(
        os.path.expanduser("~"), ".cache", "mixreplay", "jax"),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    assert compile_cache_env({"XDG_CACHE_HOME": "/x"})["JAX_COMPILATION_CACHE_DIR"] == \
        "/x/mixreplay/jax" == default_compile_cache_dir({"XDG_CACHE_HOME": "/x"})


def test_the_callers_settings_win_and_an_empty_folder_turns_the_cache_off():
    env = compile_cache_env({"JAX_COMPILATION_CACHE_DIR": "/c",
                             "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5"})
    assert env["JAX_COMPILATION_CACHE_DIR"] == "/c"
    assert env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] == "0.5"
    assert compile_cache_env({"JAX_COMPILATION_CACHE_DIR": ""})["JAX_COMPILATION_CACHE_DIR"] == ""


def test_ray_tasks_get_a_chosen_folder_but_not_this_machines_default(monkeypatch):
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/shared/cache")
    assert worker_env()["JAX_COMPILATION_CACHE_DIR"] == "/shared/cache"
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", default_compile_cache_dir())
    env = worker_env()
    assert "JAX_COMPILATION_CACHE_DIR" not in env
    assert env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] == \
        os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]
