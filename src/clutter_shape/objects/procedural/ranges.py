"""Parameter ranges of the procedural generators, kept as data in ``ranges.json``.

Each parameter has a ``train`` interval and a wider ``test`` (held-out) interval.
Held-out draws come from ``test`` and are redrawn while every parameter falls inside
``train``: the rule of :meth:`clutter_shape.objects.deformation.DeformationConfig.sample`,
so every held-out instance differs from anything training saw in at least one way.
Integer parameters encode discrete choices (a profile style, a flag, a count) and are
drawn uniformly from their closed integer interval.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from importlib.resources import files

import numpy as np

from clutter_shape.errors import ClutterShapeError

RANGES_FILE = "ranges.json"
MAX_HELD_OUT_DRAWS = 10_000


@dataclass(frozen=True)
class ParameterRange:
    """One generator parameter: its training and held-out intervals."""

    name: str
    train: tuple[float, float]
    test: tuple[float, float]
    integer: bool = False

    def to_json(self) -> dict:
        data: dict = {"train": [float(v) for v in self.train], "test": [float(v) for v in self.test]}
        if self.integer:
            data["integer"] = True
        return data

    def in_train(self, value: float) -> bool:
        return self.train[0] <= value <= self.train[1]


@dataclass(frozen=True)
class ParameterRanges:
    """The parameters of one category's generator, in file order."""

    category: str
    parameters: tuple[ParameterRange, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def to_json(self) -> dict:
        """Plain JSON (as recorded in dataset.json): {name: {"train": [lo, hi], "test": [lo, hi]}}."""
        return {p.name: p.to_json() for p in self.parameters}

    @classmethod
    def from_json(cls, category: str, data: dict) -> ParameterRanges:
        parameters = []
        for name, entry in data.items():
            try:
                train = (float(entry["train"][0]), float(entry["train"][1]))
                test = (float(entry["test"][0]), float(entry["test"][1]))
            except (KeyError, IndexError, TypeError, ValueError) as error:
                raise ClutterShapeError(f"procedural range {category}.{name} needs train and test [lo, hi]") from error
            if not (test[0] <= train[0] <= train[1] <= test[1]):
                raise ClutterShapeError(f"procedural range {category}.{name}: test {test} must contain train {train}")
            parameters.append(ParameterRange(name, train, test, bool(entry.get("integer", False))))
        return cls(category, tuple(parameters))

    def sample(self, rng: np.random.Generator, held_out: bool) -> dict[str, float]:
        """One parameter set; held-out sets have at least one value outside ``train``."""
        for _ in range(MAX_HELD_OUT_DRAWS):
            values = {}
            for p in self.parameters:
                lo, hi = p.test if held_out else p.train
                if p.integer:
                    values[p.name] = float(rng.integers(round(lo), round(hi) + 1))
                else:
                    values[p.name] = float(rng.uniform(lo, hi))
            if not held_out or not all(p.in_train(values[p.name]) for p in self.parameters):
                return values
        raise ClutterShapeError(f"procedural ranges of {self.category}: test ranges never leave the train ranges")


@cache
def _load(path_text: str) -> dict[str, ParameterRanges]:
    data = json.loads(path_text)
    return {category: ParameterRanges.from_json(category, entry) for category, entry in data.items()}


def load_ranges() -> dict[str, ParameterRanges]:
    """Every category's ranges from the package data file ``ranges.json``."""
    text = files("clutter_shape.objects.procedural").joinpath(RANGES_FILE).read_text()
    return dict(_load(text))
