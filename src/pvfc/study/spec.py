"""Study files: a base scenario, a grid and random draws of any scenario keys.

A study is validated like a scenario (:class:`pvfc.scenarios.base.Model`: unknown keys
are refused with a did-you-mean) and expanded into variants, each a mapping
``{"key.path": value}`` applied to the base scenario by :func:`load_scenario`'s dotted
assignments. Variants whose compiled structure differs
(:func:`pvfc.scenarios.build.structure_of`: the robot count, timing, plant, field, the
sensors' branches, duration; not the numbers, which are traced parameters) are put in
separate groups; each group is cut into chunks, and each
chunk is one :func:`pvfc.scenarios.batch.simulate_batch` call (one compilation per
group and worker, thanks to the persistent compilation cache).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from pvfc.scenarios.base import Model
from pvfc.scenarios.build import build, structure_key
from pvfc.scenarios.limits import check_variants
from pvfc.scenarios.load import (
    ScenarioError,
    format_errors,
    load_scenario,
    parse_yaml,
    read_mapping,
    validate,
)
from pvfc.scenarios.schema import Scenario

#: default variants per chunk: small enough that a lost chunk costs little, large
#: enough that vmap amortises the per-step overhead (benchmarks/results.md)
DEFAULT_CHUNK = 16
# the stream of the per-variant noise seeds (the random keys use [seed, 0], [seed, 1], …)
_SEED_STREAM = 0x5EED


class Uniform(Model):
    """``low + (high - low) U(0, 1)``; with ``relative``, a factor on the base value.

    Attributes
    ----------
    type : str
        ``uniform``.
    low, high : float
        The interval.
    relative : bool
        Draw a factor and multiply the base scenario's value at the key by it.
    """

    type: Literal["uniform"]
    low: float
    high: float
    relative: bool = False

    @model_validator(mode="after")
    def _ordered(self) -> Uniform:
        if not self.low <= self.high:
            raise ValueError(f"low ({self.low:g}) must not exceed high ({self.high:g})")
        return self


class Normal(Model):
    """``mean + std N(0, 1)``; with ``relative``, a factor on the base value.

    Attributes
    ----------
    type : str
        ``normal``.
    mean, std : float
        Mean and standard deviation.
    relative : bool
        Draw a factor and multiply the base scenario's value at the key by it.
    """

    type: Literal["normal"]
    mean: float
    std: Annotated[float, Field(ge=0)]
    relative: bool = False


class LogNormal(Model):
    """``exp(mean + sigma N(0, 1))``; with ``relative``, a factor on the base value.

    Attributes
    ----------
    type : str
        ``lognormal``.
    mean, sigma : float
        Mean and standard deviation of the logarithm.
    relative : bool
        Draw a factor and multiply the base scenario's value at the key by it.
    """

    type: Literal["lognormal"]
    mean: float = 0.0
    sigma: Annotated[float, Field(ge=0)]
    relative: bool = False


class Choice(Model):
    """One of ``values``, each equally likely.

    Attributes
    ----------
    type : str
        ``choice``.
    values : list
        The values (numbers, strings, lists: anything a scenario key accepts).
    """

    type: Literal["choice"]
    values: Annotated[list[Any], Field(min_length=1)]


Distribution = Annotated[Uniform | Normal | LogNormal | Choice, Field(discriminator="type")]


class Study(Model):
    """A study file (YAML or TOML).

    Attributes
    ----------
    name : str
        Name of the study.
    description : str
        Free text.
    base : str or dict
        Preset name, scenario file (relative to the study file) or inline scenario.
    set : dict
        Fixed ``key.path: value`` changes of the base (``duration: 10``).
    grid : dict
        ``key.path: [values]``; the variants are the product of the lists.
    random : dict
        ``key.path: distribution``; ``samples`` draws per grid point.
    samples : int
        Random draws (per grid point); 0 without ``random``.
    seed : int
        Seed of the random draws.
    keep : str
        ``metrics`` (one table row per variant), ``summary`` (and each variant's
        ``summary.json`` content as a column) or ``arrays`` (and each variant's
        ``result.nc`` under ``arrays/``).
    chunk_size : int
        Variants per task (one ``vmap`` call). A group's last, shorter chunk is padded
        to this size, so each group compiles one program per worker.
    retries : int
        Times Dask retries a chunk whose task failed.
    noise_seed : str
        ``per_variant`` (default): with ``random`` keys, each variant gets its own
        sensor-noise seed (the scenario's ``seed``, drawn from ``seed`` in a stream of
        its own and kept as the table's ``seed`` column), so a Monte Carlo study samples
        the noise too. ``shared``: every variant keeps the base scenario's seed (common
        random numbers, as grid-only studies always do). A study that gives ``seed``
        itself in ``set``, ``grid`` or ``random`` keeps what it gives.
    """

    name: str = "study"
    description: str = ""
    base: str | dict = "paper"
    set: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(default_factory=dict)
    random: dict[str, Distribution] = Field(default_factory=dict)
    samples: Annotated[int, Field(ge=0)] = 0
    seed: int = 0
    keep: Literal["metrics", "summary", "arrays"] = "metrics"
    chunk_size: Annotated[int, Field(ge=1, le=4096)] = DEFAULT_CHUNK
    retries: Annotated[int, Field(ge=0, le=100)] = 2
    noise_seed: Literal["per_variant", "shared"] = "per_variant"


def study_preset_names() -> list[str]:
    """Names of the packaged study presets.

    Returns
    -------
    list of str
    """
    root = resources.files("pvfc.study") / "presets"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


@dataclass
class Plan:
    """A study expanded: its variants, their groups and chunks.

    Attributes
    ----------
    study : Study
        The validated study.
    base : Scenario
        The base scenario with ``set`` applied.
    variants : list of dict
        One ``{"key.path": value}`` per variant; the variant id is its index.
    chunks : dict
        Chunk id → list of variant ids (a chunk never mixes groups).
    keys : list of str
        The varied keys (grid first, then random), the table's value columns.
    digest : str
        SHA-256 of the study and its resolved base: what ``--out`` is checked against.
    groups : list of str
        The structure groups (each compiled once per worker), as canonical JSON.
    """

    study: Study
    base: Scenario
    variants: list[dict]
    chunks: dict[str, list[int]]
    keys: list[str]
    digest: str
    groups: list[str] = field(default_factory=list)


def read_study(source: str | Path | dict | Study) -> tuple[Study, Path | None]:
    """A validated :class:`Study` and the folder relative paths are read from.

    Parameters
    ----------
    source
        A study preset name, a ``.yaml``/``.toml`` file, a mapping or a ``Study``.

    Returns
    -------
    tuple
        ``(study, folder)``; the folder is ``None`` for presets and mappings.

    Raises
    ------
    ScenarioError
        Naming the key, the value and what is allowed.
    """
    if isinstance(source, Study):
        return source, None
    folder = None
    if isinstance(source, dict):
        data = source
    elif str(source) in study_preset_names():
        text = (resources.files("pvfc.study") / "presets" / f"{source}.yaml").read_text("utf-8")
        data = parse_yaml(text, f"study preset {source!r}")
    else:
        p = Path(source)
        if p.suffix.lower() not in (".yaml", ".yml", ".toml", ".json"):
            raise ScenarioError(
                f"study {str(source)!r}: neither a study file (.yaml, .toml) nor a study "
                f"preset ({', '.join(study_preset_names())})"
            )
        data = read_mapping(p)
        folder = p.parent
    try:
        return Study.model_validate(data), folder
    except ValidationError as e:
        raise ScenarioError("study: " + format_errors(e).replace("\n", "\nstudy: ")) from None


def get_path(data: Any, dotted: str) -> Any:
    """The value at ``a.b.0.c`` in nested mappings and lists.

    Parameters
    ----------
    data
        Nested mappings and lists (a dumped scenario).
    dotted
        The key path.

    Returns
    -------
    Any
        The value.

    Raises
    ------
    KeyError
        The path does not exist.
    """
    node = data
    for k in dotted.split("."):
        if isinstance(node, list) and k.isdigit() and int(k) < len(node):
            node = node[int(k)]
        elif isinstance(node, dict) and k in node:
            node = node[k]
        else:
            raise KeyError(dotted)
    return node


def _base_value(base: Scenario, key: str) -> float:
    d = base.model_dump(mode="json")
    try:
        v = get_path(d, key)
    except KeyError:
        # robots.each.i.x falls back to the robot preset's value as built
        v = None
        parts = key.split(".")
        if parts[:2] == ["robots", "each"] and len(parts) == 4:
            v = getattr(build(base).robots[int(parts[2])], parts[3], None)
    if not isinstance(v, int | float) or isinstance(v, bool):
        raise ScenarioError(
            f"random.{key}: relative: true needs a number at {key} in the base scenario, "
            f"found {v!r}"
        )
    return float(v)


def _draw(base: Scenario, key: str, dist, n: int, rng: np.random.Generator) -> list:
    if isinstance(dist, Choice):
        idx = rng.integers(0, len(dist.values), size=n)
        return [dist.values[i] for i in idx]
    if isinstance(dist, Uniform):
        x = rng.uniform(dist.low, dist.high, size=n)
    elif isinstance(dist, Normal):
        x = dist.mean + dist.std * rng.standard_normal(n)
    else:
        x = np.exp(dist.mean + dist.sigma * rng.standard_normal(n))
    if dist.relative:
        x = x * _base_value(base, key)
    return [float(v) for v in x]


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def plan(source) -> Plan:
    """Expand a study into variants, groups and chunks.

    Every variant's scenario is validated here, so a bad key or value is reported
    before anything runs, naming the variant and the key.

    Parameters
    ----------
    source
        A study preset, file, mapping or :class:`Study`.
    Returns
    -------
    Plan

    Raises
    ------
    ScenarioError
        An invalid study or variant.
    """
    study, folder = read_study(source)
    if isinstance(study.base, dict):
        base = validate(study.base)
    else:
        b = study.base
        if folder is not None and Path(b).suffix.lower() in (".yaml", ".yml", ".toml"):
            b = str(folder / b)
        base = load_scenario(b)
    if study.set:
        try:
            base = load_scenario(base, *(f"{k}={json.dumps(v)}" for k, v in study.set.items()))
        except ScenarioError as e:
            raise ScenarioError(f"study: set: {e}") from None
    if study.random and study.samples == 0:
        raise ScenarioError("study: samples: random keys are given, so samples must be ≥ 1")
    if not study.random and study.samples:
        raise ScenarioError("study: samples: given without random keys (add random:)")
    both = set(study.grid) & set(study.random)
    if both:
        raise ScenarioError(f"study: {sorted(both)[0]}: in both grid and random")
    n_grid = float(np.prod([float(len(v)) for v in study.grid.values()]))
    check_variants(n_grid * max(study.samples, 1), "study: grid × samples")
    grid_points = [dict(zip(study.grid, vals, strict=True))
                   for vals in itertools.product(*study.grid.values())]  # fmt: skip
    n_rand = max(study.samples, 1)
    draws: dict[str, list] = {}
    n_total = len(grid_points) * n_rand
    for i, (key, dist) in enumerate(study.random.items()):
        # one stream per key: adding a key leaves the others' draws unchanged
        rng = np.random.default_rng([study.seed, i])
        draws[key] = _draw(base, key, dist, n_total, rng)
    seeds = None
    given = "seed" in study.set or "seed" in study.grid or "seed" in study.random
    if study.random and study.noise_seed == "per_variant" and not given:
        # a stream apart from the keys' (which use [seed, key index]), so adding the
        # seed column leaves every key's draws unchanged
        rng = np.random.default_rng([study.seed, _SEED_STREAM])
        seeds = [int(x) for x in rng.integers(0, 2**31 - 1, size=n_total)]
    variants = []
    for g, point in enumerate(grid_points):
        for r in range(n_rand):
            v = dict(point)
            for key in study.random:
                v[key] = draws[key][g * n_rand + r]
            if seeds is not None:
                v["seed"] = seeds[g * n_rand + r]
            variants.append(v)
    groups: dict[str, list[int]] = {}
    for vid, v in enumerate(variants):
        try:
            s = load_scenario(base, *(f"{k}={json.dumps(x)}" for k, x in v.items()))
        except ScenarioError as e:
            raise ScenarioError(f"study: variant {vid} ({_canonical(v)}): {e}") from None
        groups.setdefault(structure_key(s, s.duration), []).append(vid)
    lanes = min(study.chunk_size, max(len(ids) for ids in groups.values()))
    if lanes != study.chunk_size:  # no lanes padded beyond the largest group
        study = study.model_copy(update={"chunk_size": lanes})
    chunks: dict[str, list[int]] = {}
    for gi, ids in enumerate(groups.values()):
        for ci in range(0, len(ids), study.chunk_size):
            chunks[f"g{gi:03d}-c{ci // study.chunk_size:05d}"] = ids[ci : ci + study.chunk_size]
    digest = hashlib.sha256(
        _canonical(
            {"study": study.model_dump(mode="json"), "base": base.model_dump(mode="json")}
        ).encode()
    ).hexdigest()
    keys = [*study.grid, *study.random, *(["seed"] if seeds is not None else [])]
    return Plan(study, base, variants, chunks, keys, digest, list(groups))


def variant_scenario(p: Plan, vid: int) -> Scenario:
    """The scenario of variant ``vid`` of a plan.

    Parameters
    ----------
    p : Plan
        The expanded study.
    vid : int
        The variant id (its row's ``id``).

    Returns
    -------
    Scenario
    """
    if not 0 <= vid < len(p.variants):
        raise ScenarioError(f"variant {vid}: no such variant (0 to {len(p.variants) - 1})")
    v = p.variants[vid]
    return load_scenario(p.base, *(f"{k}={json.dumps(x)}" for k, x in v.items()))
