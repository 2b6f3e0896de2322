"""Settings dataclasses read back from JSON (model files keep their configuration as JSON)."""

from __future__ import annotations

from dataclasses import asdict, fields
from typing import Any, Self, TypeVar

T = TypeVar("T")


def dataclass_from_json(kind: type[T], data: dict[str, Any]) -> T:
    """``kind(**data)`` with JSON lists turned back into tuples and keys ``kind`` does not
    know dropped (a file written by a later version still loads)."""
    known = {f.name for f in fields(kind)}  # type: ignore[arg-type]
    return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in known})


class JsonSettings:
    """A settings dataclass that model files keep as JSON: ``to_json`` and ``from_json``."""

    def to_json(self) -> dict:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_json(cls, data: dict) -> Self:
        return dataclass_from_json(cls, data)
