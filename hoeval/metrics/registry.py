"""The registry of metric families: which metrics exist, their units and conventions.

A *family* is a group of metrics computed together from the same intermediate results (the
Chamfer distance and the F-scores share one set of nearest-neighbour distances, for
example). Each family module registers itself with :func:`register`, naming

- the metrics it produces (column name, unit, direction),
- the conventions it depends on (names of fields of :class:`hoeval.metrics.Conventions`),
- ``evaluate(sample) -> dict[str, float]``, the adapter that pulls the arrays out of a
  per-sample context (:class:`hoeval.metrics.sample.SampleContext`, its conventions in
  ``sample.conv``) and calls the family's pure functions.

A report can then list exactly what was computed and under which convention.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

from hoprep.errors import InputError

__all__ = ["MetricSpec", "Family", "register", "families", "metric_specs", "select"]


@dataclass(frozen=True)
class MetricSpec:
    """One reported number.

    Attributes
    ----------
    name : str
        Column name, unit included (``cd_hand_cm2``).
    unit : str
        Human-readable unit (``cm^2``, ``mm``, ``%``, ``1`` for a fraction).
    higher_is_better : bool
        Direction of the metric (for leaderboards).
    description : str
        One line, for the printed table and the docs.
    """

    name: str
    unit: str
    higher_is_better: bool
    description: str


@dataclass(frozen=True)
class Family:
    """A group of metrics computed together by one ``evaluate`` adapter."""

    name: str
    metrics: tuple[MetricSpec, ...]
    conventions: tuple[str, ...]
    evaluate: Callable

    @property
    def metric_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.metrics)


_FAMILIES: dict[str, Family] = {}


def register(name: str, metrics: Iterable[MetricSpec], conventions: Iterable[str]):
    """Decorator registering ``evaluate(sample) -> dict`` as family ``name``."""

    def deco(evaluate: Callable) -> Callable:
        specs = tuple(metrics)
        taken = {m for fam in _FAMILIES.values() if fam.name != name for m in fam.metric_names}
        clash = taken.intersection(m.name for m in specs)
        if clash:
            raise ValueError(f"metric names {sorted(clash)} already registered")
        _FAMILIES[name] = Family(name, specs, tuple(conventions), evaluate)
        return evaluate

    return deco


def families() -> list[Family]:
    """Every registered family, in registration order (the column order of reports)."""
    return list(_FAMILIES.values())


def metric_specs() -> dict[str, MetricSpec]:
    """Every registered metric by name, in report order."""
    return {m.name: m for fam in _FAMILIES.values() for m in fam.metrics}


def select(names: Iterable[str] | None) -> list[Family]:
    """Return the families needed for ``names`` (family or metric names; ``None``: all).

    A metric name selects its whole family (its siblings cost nothing extra).

    Raises
    ------
    HoprepError
        When a name is neither a family nor a metric.
    """
    if names is None:
        return families()
    wanted: set[str] = set()
    for raw in names:
        name = raw.strip()
        if not name:
            continue
        owner = next((f for f in _FAMILIES.values() if name == f.name or name in f.metric_names),
                     None)
        if owner is None:
            known = ", ".join(list(_FAMILIES) + list(metric_specs()))
            raise InputError(None, f"unknown metric or family {name!r}; known: {known}")
        wanted.add(owner.name)
    return [f for f in _FAMILIES.values() if f.name in wanted]
