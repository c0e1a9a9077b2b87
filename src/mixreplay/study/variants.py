"""Study axes besides p: named variants of one study, each a set of overrides.

A variant runs the study's own (p, seed) grid with a few settings changed, in its own
sub-folder of the run folder (`variants/NAME/`), sharing every stage it can with the
others (`study.runner`). Declared in the study's TOML file:

    [[variant]]
    name = "expert"
    demonstrator = "expert"

    [[variant]]
    name = "expert-canonical"
    use = ["expert", "canonical"]       # preset variants, combined

or on the command line, `--variants ITEM,ITEM,...` where an item is an axis (all its
preset variants: `quality`, `alignment`, `budget`, `mixing`), a variant's name (a preset one or
one the TOML file declares), or names joined by `+` (one variant combining them, e.g.
`expert+canonical`). Without `--variants` the TOML file's variants run.

Refused before anything runs (ConfigError naming the variant and the field): unknown
names, unknown fields, fields every variant must share (the (p, seed) grid, the
training length and evaluation grid, the shared self-exploration, the report's
settings), two parts of one variant setting the same field, duplicate names.
Variants whose settings come out equal are run once (`same_as`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mixreplay.options import ConfigError
from mixreplay.study.config import (
    EXECUTION_FIELDS,
    SWEEP_FIELDS,
    StudyConfig,
    _merge,
    load_study_config,
    read_toml,
)

AXES: dict[str, dict[str, dict[str, Any]]] = {
    "quality": {
        "expert": {"demonstrator": "expert"},
        "path": {"demonstrator": "path"},
        "human-like": {"demonstrator": "human-like"},
        "noisy": {"demonstrator": "noisy"},
        "random-keys": {"demonstrator": "random-keys"},
    },
    "alignment": {
        "as-recorded": {"alignment": "as-recorded"},
        "nearest-key": {"alignment": "nearest-key"},
        "canonical": {"alignment": "canonical"},
    },
    "budget": {
        "budget-1k": {"demo_budget": 1_000},
        "budget-10k": {"demo_budget": 10_000},
        "budget-100k": {"demo_budget": 100_000},
    },
    "mixing": {
        "buffer": {"mixing": "buffer"},
        "batch-exact": {"mixing": "batch-exact"},
        "batch-bernoulli": {"mixing": "batch-bernoulli"},
        "schedule": {"mixing": "schedule",
                     "schedule": {"kind": "linear", "p0": 0.75, "p1": 0.25}},
        "priority": {"mixing": "priority"},
    },
}
"""The preset axes and their variants (name -> overrides)."""
PRESET_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    name: (axis, overrides) for axis, variants in AXES.items()
    for name, overrides in variants.items()}
"""Every preset variant: name -> (its axis, its overrides)."""

_SHARED = {
    **{k: "the variants share the (p, seed) grid, so that they can be compared cell by cell"
       for k in SWEEP_FIELDS},
    **{k: "it decides how the study runs, not a variant's results"
       for k in EXECUTION_FIELDS},
    **{k: "the variants share the training length and evaluation grid (AUC, convergence "
          "and volatility are compared across variants)"
       for k in ("episodes", "checkpoint_every", "eval_every")},
    **{k: "the evaluation layouts and their planner verdicts are shared by every variant"
       for k in ("eval_layouts",)},
    **{k: "the self-exploration dataset is shared by every variant"
       for k in ("exploration", "exploration_transitions", "learning_starts", "data_seed",
                 "data_seeds", "data_dir")},
    **{k: "a report setting, the same for every variant"
       for k in ("eval_policy", "success_fraction", "allow_source_mismatch")},
}
"""Fields a variant may not override, with the reason."""
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
"""A variant's name (it names a folder; `+` joins names on the command line)."""


def variant_fields() -> list[str]:
    """The StudyConfig fields a variant may override."""
    import dataclasses

    return [f.name for f in dataclasses.fields(StudyConfig) if f.name not in _SHARED]


@dataclass(frozen=True)
class Variant:
    """One variant of a study: its name, overrides and resulting settings."""

    name: str
    overrides: dict[str, Any]
    """The fields it changes (JSON types; `learner` a table of LearnerConfig fields)."""
    cfg: StudyConfig
    """The study's settings with the overrides."""
    axes: tuple[str, ...] = ()
    """The preset axes its parts come from ('custom' for the TOML file's own keys)."""
    same_as: str | None = None
    """The earlier variant with the same settings, whose cells it reuses (None: itself)."""

    def to_dict(self) -> dict[str, Any]:
        """The study.json entry."""
        return {"name": self.name, "overrides": self.overrides, "axes": list(self.axes),
                "same_as": self.same_as}


def _check_name(name: Any, where: str) -> str:
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ConfigError(f"{where}name: {name!r} is not a valid variant name (letters, "
                          "digits, '.', '_', '-'; at most 64 characters)")
    if name in AXES:
        raise ConfigError(f"{where}name: {name!r} is an axis name ({', '.join(AXES)}); "
                          "choose another")
    return name


def _check_fields(overrides: dict[str, Any], where: str) -> None:
    allowed = variant_fields()
    for key in overrides:
        if key in _SHARED:
            raise ConfigError(f"{where}{key}: cannot be set per variant ({_SHARED[key]}); "
                              f"a variant may set: {', '.join(allowed)}")
        if key not in allowed:
            raise ConfigError(f"{where}{key}: unknown field (a variant may set: "
                              f"{', '.join(allowed)})")


def _combine(parts: list[tuple[str, dict[str, Any]]], where: str) -> dict[str, Any]:
    """The union of the parts' overrides; a field set by two parts is refused."""
    out: dict[str, Any] = {}
    owner: dict[str, str] = {}
    for label, overrides in parts:
        for key, value in overrides.items():
            if key in owner:
                raise ConfigError(f"{where}{key}: set by both {owner[key]} and {label} "
                                  "(conflicting axes: one variant takes one value per field)")
            owner[key] = label
            out[key] = value
    return out


def declared_variants(tables: Any, *, where: str) -> dict[str, tuple[dict[str, Any],
                                                                     tuple[str, ...]]]:
    """The TOML file's `[[variant]]` tables: name -> (overrides, axes), checked."""
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(f"{where}variant: expected [[variant]] tables, got {tables!r}")
    out: dict[str, tuple[dict[str, Any], tuple[str, ...]]] = {}
    for i, table in enumerate(tables):
        table = dict(table)
        here = f"{where}variant {i + 1}: "
        name = _check_name(table.pop("name", None), here)
        here = f"{where}variant {name!r}: "
        if name in out:
            raise ConfigError(f"{here}name: declared twice (variant names must be unique)")
        use = table.pop("use", [])
        if not isinstance(use, list) or not all(isinstance(u, str) for u in use):
            raise ConfigError(f"{here}use: expected a list of preset variant names, got {use!r}")
        parts, axes = [], []
        for u in use:
            if u not in PRESET_VARIANTS:
                raise ConfigError(f"{here}use: {u!r} is not a preset variant (allowed: "
                                  f"{', '.join(PRESET_VARIANTS)})")
            axis, overrides = PRESET_VARIANTS[u]
            parts.append((f"{u!r} (axis {axis})", overrides))
            axes.append(axis)
        _check_fields(table, here)
        if table:
            parts.append(("the variant's own keys", table))
            axes.append("custom")
        if not parts:
            raise ConfigError(f"{here}overrides nothing (give fields to change or `use`)")
        out[name] = (_combine(parts, here), tuple(dict.fromkeys(axes)))
    return out


def _expand(selection: str, declared: dict[str, tuple[dict[str, Any], tuple[str, ...]]]
            ) -> list[tuple[str, dict[str, Any], tuple[str, ...]]]:
    """--variants ITEM,... -> [(name, overrides, axes)] in order."""
    known = {**{n: (o, (a,)) for n, (a, o) in PRESET_VARIANTS.items()}, **declared}
    allowed = (f"axes {', '.join(AXES)}; variants {', '.join(known)}; or names joined by "
               "'+'")
    out = []
    items = [s.strip() for s in selection.split(",")]
    if not any(items):
        raise ConfigError(f"--variants: give at least one axis or variant ({allowed})")
    for item in items:
        if not item:
            raise ConfigError(f"--variants: {selection!r} has an empty item ({allowed})")
        if item in AXES:
            out += [(n, o, (item,)) for n, o in AXES[item].items()]
            continue
        names = item.split("+")
        for n in names:
            if n not in known:
                raise ConfigError(f"--variants: {n!r} is not an axis or a variant "
                                  f"(allowed: {allowed})")
        if len(names) == 1:
            overrides, axes = known[item]
            out.append((item, overrides, axes))
            continue
        if len(set(names)) != len(names):
            raise ConfigError(f"--variants: {item!r} names a variant twice")
        where = f"--variants: variant {item!r}: "
        overrides = _combine([(repr(n), known[n][0]) for n in names], where)
        axes = tuple(dict.fromkeys(a for n in names for a in known[n][1]))
        out.append((item, overrides, axes))
    return out


def build_variants(base: StudyConfig, tables: Any = None, selection: str | None = None, *,
                   where: str = "") -> list[Variant]:
    """The variants of a study: `selection` (the --variants value) over the TOML file's
    `[[variant]]` tables, or all of those tables without it; [] for a study without
    variants. Every variant's settings are validated here (ConfigError naming the
    variant and the field)."""
    declared = declared_variants(tables, where=where) if tables is not None else {}
    if selection is not None:
        chosen = _expand(selection, declared)
    else:
        chosen = [(n, o, a) for n, (o, a) in declared.items()]
    variants: list[Variant] = []
    seen: dict[str, str] = {}
    for name, overrides, axes in chosen:
        if any(v.name == name for v in variants):
            raise ConfigError(f"--variants: variant {name!r} is chosen twice (duplicate "
                              "name; each variant runs once)")
        _check_fields(overrides, f"variant {name!r}: ")
        cfg = _merge(base, dict(overrides), where=f"variant {name!r}: ")
        key = repr(sorted(cfg.to_dict().items()))
        variants.append(Variant(name, dict(overrides), cfg, axes, seen.get(key)))
        seen.setdefault(key, name)
    return variants


def load_study(preset: str = "default", config_file: str | Path | None = None,
               overrides: dict[str, Any] | None = None, selection: str | None = None
               ) -> tuple[StudyConfig, list[Variant]]:
    """`load_study_config` and the variants (`build_variants`) of the TOML file's
    `[[variant]]` tables and the --variants selection."""
    cfg = load_study_config(preset, config_file, overrides)
    tables = None
    where = ""
    if config_file is not None:
        tables = read_toml(Path(config_file)).get("variant")
        where = f"{config_file}: "
    return cfg, build_variants(cfg, tables, selection, where=where)
