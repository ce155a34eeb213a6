"""The base of a policy's configuration: a dataclass that fully describes a policy and is saved as ``config.json``.

A backbone's config subclasses :class:`PolicyConfig` and declares its fields (architecture, I/O shapes, the three
window lengths the engine reads: ``n_obs_steps``, ``horizon``, ``n_action_steps``) and a ``type`` field naming the
backbone. :meth:`PolicyConfig.to_dict` and :meth:`PolicyConfig.from_dict` are the JSON round trip: tuples are written
as lists and read back as tuples, and an unknown key is an error naming the known ones (a checkpoint of another
version or backbone is refused rather than half-read).
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any


def _is_tuple_type(tp: Any) -> bool:
    """Whether an annotation is a tuple (``tuple[int, ...]``, ``tuple | None``, ...)."""
    if tp is tuple or typing.get_origin(tp) is tuple:
        return True
    return any(_is_tuple_type(a) for a in typing.get_args(tp)) if typing.get_origin(tp) in (typing.Union,
                                                                                          _UnionType) else False


try:  # ``X | Y`` annotations evaluate to types.UnionType
    from types import UnionType as _UnionType
except ImportError:  # pragma: no cover
    _UnionType = typing.Union


class PolicyConfig:
    """Mixin of a policy's config dataclass: the ``config.json`` round trip. Subclasses are ``@dataclass``es."""

    def to_dict(self) -> dict:
        """The config as JSON-ready values (tuples become lists)."""
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict):
        """The config from :meth:`to_dict`'s output; an unknown key is a ``ValueError`` naming the known ones."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(fields))
        if unknown:
            raise ValueError(f"unknown {cls.__name__} keys: {unknown} (known: {sorted(fields)})")
        hints = typing.get_type_hints(cls)
        values = {k: tuple(v) if isinstance(v, list) and _is_tuple_type(hints.get(k)) else v for k, v in d.items()}
        return cls(**values)
