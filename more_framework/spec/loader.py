"""Load an edit spec: YAML through omegaconf (interpolation, ``key.path=value`` overrides), then pydantic.

Errors come back as :class:`SpecError`, whose message fits on one screen: the field path, the bad value and
what is allowed.

A spec is a page of settings, and loading one is bounded so that a hostile or broken file fails at once with a
SpecError rather than exhausting time or memory: the file (and the overrides) are at most
:data:`MAX_SPEC_BYTES`, YAML anchors may expand to at most :data:`MAX_YAML_NODES` nodes, and interpolation is
limited to ``${key.path}`` references (relative ones included) that nest at most
:data:`MAX_INTERPOLATION_DEPTH` deep and expand the spec to at most :data:`MAX_RESOLVED_CHARS` characters. The
size is worked out from the unresolved spec before omegaconf resolves anything. Resolvers (``${oc.env:...}``,
``${oc.decode:...}``, any ``${name:...}``) are refused: a spec never reads the environment, so nothing secret can
reach a report or the zoo's provenance.
"""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any, get_args, get_origin

import yaml
from omegaconf import OmegaConf
from pydantic import BaseModel, ValidationError

from .schema import EditSpec, edit_spec_model


class SpecError(ValueError):
    """A spec that cannot be used; ``str(err)`` is the message to show the user."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = problems
        lines = [f"invalid spec {source}:"] + [f"  - {p}" for p in problems]
        super().__init__("\n".join(lines))


#: the largest spec file, and the most bytes of command-line overrides, that are read
MAX_SPEC_BYTES = 1_000_000
#: YAML nodes a spec may have once anchors and aliases are expanded
MAX_YAML_NODES = 100_000
#: characters of all the spec's values (and keys) after interpolation
MAX_RESOLVED_CHARS = 1_000_000
#: interpolations nested in one another (``a: ${b}``, ``b: ${c}``, ... counts one per step)
MAX_INTERPOLATION_DEPTH = 16

_RESOLVER = re.compile(r"\$\{\s*([A-Za-z_][\w.\-]*)\s*:")
_NODE_REF = re.compile(r"\$\{(\.*)([\w\-]+(?:\.[\w\-]+)*)\}")
_MISSING = object()


def _field(path: tuple) -> str:
    return ".".join(str(p) for p in path) or "(top level)"


def _read_bounded(path: Path, overrides: list[str], source: str) -> str:
    """The spec's text, refused (without reading further) when the file or the overrides are too large to be
    settings; reads at most MAX_SPEC_BYTES + 1 bytes, so even an endless file (a device, a pipe) fails fast."""
    total = sum(len(o.encode()) for o in overrides)
    if total > MAX_SPEC_BYTES:
        raise SpecError(source, [f"the overrides are {total:,} bytes; at most {MAX_SPEC_BYTES:,} are read"])
    with open(path, "rb") as f:
        data = f.read(MAX_SPEC_BYTES + 1)
    if len(data) > MAX_SPEC_BYTES:
        size = path.stat().st_size
        shown = f"{size:,} bytes" if size > MAX_SPEC_BYTES else f"more than {MAX_SPEC_BYTES:,} bytes"
        raise SpecError(source, [f"the file is {shown}; a spec may be at most {MAX_SPEC_BYTES:,} bytes"])
    return data.decode()


def _check_yaml_nodes(text: str, source: str, what: str = "the YAML") -> None:
    """Refuse YAML whose anchors and aliases expand to more than MAX_YAML_NODES nodes (or to a cycle); PyYAML
    shares an aliased node, omegaconf would copy it at every use."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except RecursionError:
        raise SpecError(source, [f"{what} is nested too deeply"]) from None
    except yaml.YAMLError:
        return  # omegaconf reports the syntax error with its position
    counts: dict[int, int] = {}
    active: set[int] = set()

    def count(node) -> int:
        if id(node) in counts:
            return counts[id(node)]
        if id(node) in active:
            raise SpecError(source, [f"{what} has a recursive alias (an anchor used inside itself)"])
        active.add(id(node))
        n = 1
        if isinstance(node, yaml.SequenceNode):
            n += sum(count(c) for c in node.value)
        elif isinstance(node, yaml.MappingNode):
            n += sum(count(k) + count(v) for k, v in node.value)
        active.discard(id(node))
        if n > MAX_YAML_NODES:
            raise SpecError(source, [f"{what} expands to more than {MAX_YAML_NODES:,} nodes (anchors and aliases "
                                     "used inside one another)"])
        counts[id(node)] = n
        return n

    if root is not None:
        try:
            count(root)
        except RecursionError:
            raise SpecError(source, [f"{what} is nested too deeply"]) from None


class _Expansion:
    """The size and interpolation depth of each node of an unresolved spec (a plain container), computed without
    resolving: a string's size is its literal text plus the sizes of the nodes it refers to. Memoised per node,
    so a chain of references that doubles at each step costs one visit per node, not an exponential number."""

    def __init__(self, raw: Any, source: str):
        self.raw, self.source = raw, source
        self.memo: dict[tuple, tuple[int, int]] = {}  # by path, every part a string
        self.active: set[tuple] = set()

    def fail(self, path: tuple, msg: str):
        raise SpecError(self.source, [f"{_field(path)}: {msg}"])

    def get(self, path: tuple, hops: int = 0) -> Any:
        """The unresolved node at ``path``, following a whole-string reference met on the way (``${b}.c``)."""
        node: Any = self.raw
        for i, part in enumerate(path):
            if isinstance(node, str):
                m = _NODE_REF.fullmatch(node.strip())
                if not m or hops > MAX_INTERPOLATION_DEPTH:
                    return _MISSING
                node = self.get(self.target(path[:i], m[1], m[2]), hops + 1)
            if isinstance(node, dict):
                node = node.get(part, node.get(int(part), _MISSING) if str(part).isdigit() else _MISSING)
            elif isinstance(node, list) and str(part).isdigit() and int(part) < len(node):
                node = node[int(part)]
            else:
                return _MISSING
        return node

    @staticmethod
    def target(path: tuple, dots: str, ref: str) -> tuple:
        """The absolute path of reference ``${<dots><ref>}`` made by the node at ``path`` (omegaconf's rule: one
        dot is the node's own container, each further dot one level up)."""
        base = path[: len(path) - len(dots)] if dots else ()
        return (*base, *ref.split("."))

    def refs(self, path: tuple, text: str) -> list[tuple[str, str]]:
        """The ``${key.path}`` references of a string; SpecError for a resolver or any other interpolation."""
        r = _RESOLVER.search(text)
        if r:
            self.fail(path, f"the resolver {r[1]!r} is not allowed in specs (${{{r[1]}:...}}); a spec never reads "
                            "the environment: write the value, or refer to another key with ${key.path}")
        found = _NODE_REF.findall(text)
        if len(found) != text.count("${"):
            self.fail(path, f"only ${{key.path}} interpolations are allowed (got {_short(text)})")
        return found

    def cost(self, path: tuple, node: Any) -> tuple[int, int]:
        """(characters, interpolation depth) of ``node`` at ``path`` once resolved."""
        if path in self.memo:
            return self.memo[path]
        if path in self.active:
            self.fail(path, "an interpolation refers back to itself")
        self.active.add(path)
        chars, depth = 0, 0
        if isinstance(node, dict):
            for k, v in node.items():
                c, d = self.cost((*path, str(k)), v)
                chars, depth = chars + len(str(k)) + c, max(depth, d)
        elif isinstance(node, list):
            for i, v in enumerate(node):
                c, d = self.cost((*path, str(i)), v)
                chars, depth = chars + 1 + c, max(depth, d)
        elif isinstance(node, str) and "${" in node:
            refs = self.refs(path, node)
            chars = len(node) - sum(len(f"${{{dots}{ref}}}") for dots, ref in refs)
            for dots, ref in refs:
                tpath = self.target(path, dots, ref)
                tnode = self.get(tpath)
                if tnode is not _MISSING:  # a missing key is omegaconf's to report
                    c, d = self.cost(tpath, tnode)
                    chars, depth = chars + c, max(depth, d + 1)
        else:
            chars = len(str(node))
        self.active.discard(path)
        if depth > MAX_INTERPOLATION_DEPTH:
            self.fail(path, f"interpolations nest more than {MAX_INTERPOLATION_DEPTH} deep")
        if chars > MAX_RESOLVED_CHARS:
            self.fail(path, f"interpolation expands this to more than {MAX_RESOLVED_CHARS:,} characters")
        self.memo[path] = (chars, depth)
        return chars, depth


def _check_interpolations(raw: Any, source: str) -> None:
    """Refuse resolvers and interpolations whose resolution would be deep or large, before resolving."""
    try:
        _Expansion(raw, source).cost((), raw)
    except RecursionError:
        raise SpecError(source, ["the spec is nested too deeply"]) from None


def _model_at(model: type[BaseModel], loc: tuple) -> type[BaseModel] | None:
    """The pydantic model class that a location (minus its last part) points into, when there is one."""
    cur: Any = model
    for part in loc:
        if isinstance(part, int):  # an item of a list of models: the same model
            continue
        if not (isinstance(cur, type) and issubclass(cur, BaseModel)):
            return None
        field = cur.model_fields.get(part)
        if field is None:
            return None
        ann = field.annotation
        candidates = [ann, *get_args(ann)] if get_origin(ann) is not None else [ann]
        cur = next((c for c in candidates if get_origin(c) is None and isinstance(c, type) and issubclass(c, BaseModel)),
                   None)
        if cur is None:
            return None
    return cur if isinstance(cur, type) and issubclass(cur, BaseModel) else None


def _short(value: Any, limit: int = 60) -> str:
    s = repr(value)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _format_error(err: dict, model: type[BaseModel]) -> str:
    # drop pydantic's union-branch tags (e.g. 'demos' for the discriminated data section)
    loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and (p in {"demos", "rollouts", "TargetCombos"}
                                                                      or p.startswith("list["))))
    path = ".".join(str(p) for p in loc) or "(top level)"
    kind = err["type"]
    if kind == "extra_forbidden":
        parent = _model_at(model, loc[:-1])
        allowed = sorted(parent.model_fields) if parent else []
        hint = f"; allowed keys here: {', '.join(allowed)}" if allowed else "; no keys are allowed here" if parent \
            else ""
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
    overrides = list(overrides or [])
    try:
        text = _read_bounded(path, overrides, source)
        _check_yaml_nodes(text, source)
        cfg = OmegaConf.load(io.StringIO(text))
        if overrides:
            bad = [o for o in overrides if "=" not in o]
            if bad:
                raise SpecError(source, [f"override {o!r} is not of the form key.path=value" for o in bad])
            for o in overrides:
                _check_yaml_nodes(o.partition("=")[2], source, f"override {o.partition('=')[0]}")
            cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(overrides))
        _check_interpolations(OmegaConf.to_container(cfg, resolve=False), source)
        data = OmegaConf.to_container(cfg, resolve=True)
    except SpecError:
        raise
    except Exception as e:  # omegaconf and yaml errors
        raise SpecError(source, [f"cannot read the YAML: {str(e).splitlines()[0]}"]) from None
    if not isinstance(data, dict):
        raise SpecError(source, ["the spec must be a mapping at the top level"])
    return validate_model(data, model, source)


def load_spec(path: str | Path, overrides: list[str] | None = None, registry=None) -> EditSpec:
    """Load and validate an edit spec: the core fields and the sections of every installed method
    (:func:`~more_framework.spec.schema.edit_spec_model`)."""
    return load_yaml_model(path, edit_spec_model(registry), overrides)


def validate_model(data: dict, model: type[BaseModel], source: str = "<dict>", prefix: str = ""):
    """``data`` validated as ``model``; SpecError with one line per problem (``prefix``: the path of ``data`` in
    the spec, e.g. ``method.options``, put before each field). The core :class:`EditSpec` stands for the spec of
    the installed methods (:func:`edit_spec_model`), so that its method sections are known."""
    if model is EditSpec:
        model = edit_spec_model()
    try:
        return model.model_validate(data)
    except ValidationError as e:
        problems = []
        for err in e.errors():
            line = _format_error(err, model)
            if prefix:
                line = prefix + ("." + line if not line.startswith("(top level)") else line[len("(top level)"):])
            if line not in problems:
                problems.append(line)
        raise SpecError(source, problems) from None


def spec_to_dict(spec: BaseModel) -> dict:
    return spec.model_dump(mode="json")
