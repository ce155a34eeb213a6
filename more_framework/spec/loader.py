"""Load an edit spec: YAML through omegaconf (interpolation, ``key.path=value`` overrides), then pydantic.

Errors come back as :class:`SpecError`, whose message fits on one screen: the field path, the bad value and
what is allowed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, get_args, get_origin

from omegaconf import OmegaConf
from pydantic import BaseModel, ValidationError

from .schema import EditSpec


class SpecError(ValueError):
    """A spec that cannot be used; ``str(err)`` is the message to show the user."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = problems
        lines = [f"invalid spec {source}:"] + [f"  - {p}" for p in problems]
        super().__init__("\n".join(lines))


def _model_at(model: type[BaseModel], loc: tuple) -> type[BaseModel] | None:
    """The pydantic model class that a location (minus its last part) points into, when there is one."""
    cur: Any = model
    for part in loc:
        if isinstance(part, int) or not (isinstance(cur, type) and issubclass(cur, BaseModel)):
            return None
        field = cur.model_fields.get(part)
        if field is None:
            return None
        ann = field.annotation
        candidates = [ann, *get_args(ann)] if get_origin(ann) is not None else [ann]
        cur = next((c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)), None)
        if cur is None:
            return None
    return cur if isinstance(cur, type) and issubclass(cur, BaseModel) else None


def _short(value: Any, limit: int = 60) -> str:
    s = repr(value)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _format_error(err: dict, model: type[BaseModel]) -> str:
    # drop pydantic's union-branch tags (e.g. 'demos' for the discriminated data section)
    loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p in {"demos", "rollouts", "TargetCombos"}
                                              or p.startswith("list[")))
    path = ".".join(str(p) for p in loc) or "(top level)"
    kind = err["type"]
    if kind == "extra_forbidden":
        parent = _model_at(model, loc[:-1])
        allowed = sorted(parent.model_fields) if parent else []
        hint = f"; allowed keys here: {', '.join(allowed)}" if allowed else ""
        return f"{path}: unknown key{hint}"
    if kind == "missing":
        return f"{path}: required field is missing"
    if kind == "union_tag_invalid":
        ctx = err.get("ctx", {})
        return f"{path}.source: {_short(ctx.get('tag'))} is not allowed; expected one of {ctx.get('expected_tags')}"
    value = err.get("input")
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if isinstance(value, dict) or "got" in msg:
        return f"{path}: {msg}"
    return f"{path}: {msg} (got {_short(value)})"


def load_yaml_model(path: str | Path, model: type[BaseModel], overrides: list[str] | None = None):
    """Read YAML ``path``, apply dot-list ``overrides`` (``edit.gamma=0.002``), resolve, validate as ``model``."""
    path = Path(path)
    source = str(path)
    if not path.exists():
        raise SpecError(source, [f"file not found: {path}"])
    try:
        cfg = OmegaConf.load(path)
        if overrides:
            bad = [o for o in overrides if "=" not in o]
            if bad:
                raise SpecError(source, [f"override {o!r} is not of the form key.path=value" for o in bad])
            cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))
        data = OmegaConf.to_container(cfg, resolve=True)
    except SpecError:
        raise
    except Exception as e:  # omegaconf and yaml errors
        raise SpecError(source, [f"cannot read the YAML: {str(e).splitlines()[0]}"]) from None
    if not isinstance(data, dict):
        raise SpecError(source, ["the spec must be a mapping at the top level"])
    return validate_model(data, model, source)


def load_spec(path: str | Path, overrides: list[str] | None = None) -> EditSpec:
    """Load and validate an edit spec."""
    return load_yaml_model(path, EditSpec, overrides)


def validate_model(data: dict, model: type[BaseModel], source: str = "<dict>"):
    try:
        return model.model_validate(data)
    except ValidationError as e:
        problems = []
        for err in e.errors():
            line = _format_error(err, model)
            if line not in problems:
                problems.append(line)
        raise SpecError(source, problems) from None


def validate_spec(data: dict, source: str = "<dict>") -> EditSpec:
    return validate_model(data, EditSpec, source)


def spec_to_dict(spec: BaseModel) -> dict:
    return spec.model_dump(mode="json")
