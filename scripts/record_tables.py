"""Building blocks of the generated tables: reading committed run records, rates with 95 % Wilson intervals,
and whether the code a record ran on still is the code of this checkout.

A row's record is stale when a source file it depends on differs from the checkout's: the framework and plugin
modules the run imported (``modules_used``, recorded at its end), less the presentation modules in
``PRESENTATION``; for a record without that list, every computational module of ``more_framework`` and the plugin
folders whose classes took part in the run (``code.plugins``). A stale or dirty record is still shown, marked, with the
files that changed, so a reader sees which numbers were made by other code.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from more_framework.eval.metrics import wilson_interval  # noqa: E402
from more_framework.records import is_more_program, load_record  # noqa: E402
from more_framework.zoo.provenance import source_files  # noqa: E402

#: framework modules that format, print or record results without computing them
PRESENTATION = ("more_framework/cli.py", "more_framework/records.py", "more_framework/progress.py",
                "more_framework/report/", "more_framework/zoo/provenance.py")

_CURRENT: dict[str, str] | None = None


def current_files() -> dict[str, str]:
    global _CURRENT
    if _CURRENT is None:
        _CURRENT = source_files()
    return _CURRENT


def report(name: str) -> dict | None:
    """The record's report, with the command that made it under ``"_command"`` (for :func:`base_now`) and when it
    was recorded under ``"_recorded"``."""
    rec = load_record(name)
    return None if rec is None else {**rec["report"], "_command": command_of(rec), "_recorded": rec.get("recorded")}


def command_of(rec: dict) -> str:
    """The record's command as a user types it: a run started as ``python -m more_framework.cli`` recorded the
    path of ``cli.py`` as its first word, which reads ``more`` here (the record itself is never changed)."""
    words = (rec.get("command") or "").split(" ", 1)
    if words and is_more_program(words[0]):
        words[0] = "more"
    return " ".join(words)


def base_now(rep: dict) -> tuple[str, str] | None:
    """``(spec, checkpoint)`` when the spec an apply/compare/tune record ran now names another base checkpoint than the
    one the run loaded (``policy.checkpoint``, overrides in the command included); else ``None``."""
    from omegaconf import OmegaConf

    cmd = command_words(rep.get("_command") or "")
    base = rep.get("base")
    then = base.get("checkpoint") if isinstance(base, dict) else base if isinstance(base, str) else None
    if cmd is None or then is None or not (ROOT / cmd[0]).is_file():
        return None
    cfg = OmegaConf.load(ROOT / cmd[0])
    # only what names the base; a record that joined its words with spaces may have split others (a flow mapping)
    overrides = [w for w in cmd[1] if w.startswith(("policy.checkpoint=", "policy="))]
    if overrides:
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(overrides))
    now = OmegaConf.select(cfg, "policy.checkpoint")
    now = str(now).removeprefix("zoo:") if now is not None else None
    return (cmd[0], now) if now is not None and now != then else None


#: spec fields that say where and under which name a run writes, not what it computes
_BOOKKEEPING = ("name", "output_dir", "overwrite")
#: spec fields that add a measurement without changing the others: a record made before one existed is not marked
#: because a spec now turns it on (its table reads "not run" where the measurement is missing)
_ADDITIVE = ("eval.robustness",)
_CLI = None


def command_words(command: str) -> tuple[str, list[str]] | None:
    """``(spec path, overrides)`` of an apply/compare/tune command, read with the CLI's own parser (so an option's
    value, e.g. ``--grid edit.gamma=...``, is not taken for an override); ``None`` for another command or one that
    does not parse."""
    import shlex

    import click
    import typer.main

    global _CLI
    try:
        words = shlex.split(command)
    except ValueError:
        return None
    if len(words) < 3 or words[0] != "more" or words[1] not in ("apply", "compare", "tune"):
        return None
    if _CLI is None:
        from more_framework.cli import app

        _CLI = typer.main.get_command(app)
    try:
        params = _CLI.commands[words[1]].make_context(words[1], words[2:], resilient_parsing=True).params
    except click.ClickException:
        return None
    return str(params["spec"]), list(params.get("overrides") or ())


def _leaves(d, prefix: str = ""):
    if isinstance(d, dict) and d:
        for k, v in d.items():
            yield from _leaves(v, f"{prefix}{k}.")
    else:
        yield prefix[:-1], d


def spec_now(rep: dict) -> list[str] | None:
    """The spec fields to which the record's command now resolves otherwise than its run did (the spec file or
    a default changed since), as ``field: ran with A, now B``; ``[]`` when it resolves to the same; ``None`` when
    it cannot be checked (another command, a spec file gone, a command that does not read back). A field added
    since the run is compared with its default (the behaviour the run had), except those in ``_ADDITIVE``; fields
    that only name outputs are not compared, nor ``policy.checkpoint`` (:func:`base_now` says that)."""
    from more_framework.spec.loader import SpecError, load_spec

    then = (rep or {}).get("spec")
    cmd = command_words(rep.get("_command") or "") if isinstance(then, dict) else None
    if cmd is None or not (ROOT / cmd[0]).is_file():
        return None
    try:
        spec = load_spec(ROOT / cmd[0], cmd[1])
    except SpecError:
        return None
    now, ran = dict(_leaves(spec.model_dump(mode="json"))), dict(_leaves(then))
    out = []
    for k, v in now.items():
        if k.split(".")[0] in _BOOKKEEPING or k == "policy.checkpoint" or _is_additive(k):
            continue
        if k in ran:
            if ran[k] != v:
                out.append(f"{k}: ran with {ran[k]!r}, now {v!r}")
            continue
        found, default = _added_default(spec, then, k)
        if found and default != v:
            out.append(f"{k}: added since the run (its default {default!r} is the run's behaviour), now {v!r}")
    return out


def _is_additive(key: str) -> bool:
    return any(key == a or key.startswith(a + ".") for a in _ADDITIVE)


def _added_default(spec, then: dict, key: str) -> tuple[bool, object]:
    """``(True, value)``: the schema default of ``key`` (a leaf of the spec's JSON dump) where ``key`` or a section
    above it did not exist when the record's run resolved its spec; a field added since keeps the old behaviour at
    its default. ``(False, None)`` where that cannot be read (a field without a default, a value that is not a
    section of the schema)."""
    from pydantic import BaseModel
    from pydantic_core import to_jsonable_python

    parts = key.split(".")
    obj, ran = spec, then
    for i, part in enumerate(parts):
        if not isinstance(obj, BaseModel) or part not in type(obj).model_fields:
            return False, None
        if isinstance(ran, dict) and part in ran:
            obj, ran = getattr(obj, part), ran[part]
            continue
        info = type(obj).model_fields[part]
        if info.is_required():
            return False, None
        value = info.get_default(call_default_factory=True)
        value = to_jsonable_python(value)
        for sub in parts[i + 1:]:
            if not isinstance(value, dict) or sub not in value:
                return False, None
            value = value[sub]
        return True, value
    return False, None


def _plugin_prefixes(code: dict) -> list[str]:
    """The checkout folders (or, for plugins/methods, the modules) of the built-in plugins that took part."""
    out = []
    for p in code.get("plugins", []):
        parts = p.get("class", "").split(".")
        if len(parts) < 3 or parts[0] != "more_plugins":
            continue
        if parts[1] == "methods" and len(parts) >= 4:  # one folder holds every method: depend on its own module
            sub = Path("plugins", "methods", parts[2])
            out.append(f"{sub}/" if (ROOT / sub).is_dir() else f"{sub}.py")
        else:
            out.append(f"plugins/{parts[1]}/")
    return sorted(set(out))


def depends_on(path: str, code: dict) -> bool:
    if path.startswith("more_framework/"):
        return not _presentation(path)
    return path in plugin_closure(code)


def _module_of(path: str) -> list[str]:
    """``plugins/a/b.py`` -> ``[more_plugins, a, b]`` (a package's ``__init__.py`` -> the package)."""
    parts = ["more_plugins", *Path(path).with_suffix("").parts[1:]]
    return parts[:-1] if parts[-1] == "__init__" else parts


def _file_of(module: list[str]) -> str | None:
    """The checkout file of a ``more_plugins`` module or package, if there is one."""
    if not module or module[0] != "more_plugins":
        return None
    base = Path("plugins", *module[1:])
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if (ROOT / f).is_file():
            return str(f)
    return None


def _imports(path: str) -> set[str]:
    """The plugin files ``path`` imports anywhere in its body (relative or ``more_plugins.`` imports), with the
    ``__init__.py`` of every package on the way."""
    import ast

    try:
        tree = ast.parse((ROOT / path).read_text())
    except (OSError, SyntaxError):
        return set()
    own = _module_of(path)
    pkg = own if path.endswith("__init__.py") else own[:-1]
    targets: list[list[str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets += [a.name.split(".") for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = (pkg[: len(pkg) - node.level + 1] if node.level else []) + (node.module or "").split(".")
            base = [x for x in base if x]
            targets.append(base)
            targets += [base + [a.name] for a in node.names]
    out = set()
    for t in targets:
        for i in range(2, len(t) + 1):  # the module and every package above it (their __init__ runs)
            f = _file_of(t[:i])
            if f:
                out.add(f)
    return out


_CLOSURES: dict[tuple[str, ...], frozenset[str]] = {}


def plugin_closure(code: dict) -> frozenset[str]:
    """The plugin files the run's numbers can depend on: the modules of the built-in plugins that took part
    (their folders; for plugins/methods, the method's own module) and every plugin module they import,
    transitively, as this checkout's sources read (a participating file whose imports changed has changed
    itself). The registry imports every installed plugin at start, so a run's ``modules_used`` lists them all;
    one that took no part is not a dependency."""
    prefixes = tuple(_plugin_prefixes(code))
    if prefixes in _CLOSURES:
        return _CLOSURES[prefixes]
    todo = ["plugins/__init__.py"] if (ROOT / "plugins" / "__init__.py").is_file() else []
    for x in prefixes:
        if x.endswith("/"):
            todo += [str(f.relative_to(ROOT)) for f in sorted((ROOT / x).rglob("*.py"))]
        elif (ROOT / x).is_file():
            todo.append(x)
            todo += [f for f in _imports(x) if f.endswith("__init__.py")]
    for f in list(todo):  # the packages above each starting module
        parts = Path(f).parts
        todo += [str(Path(*parts[:i], "__init__.py")) for i in range(2, len(parts))
                 if (ROOT / Path(*parts[:i], "__init__.py")).is_file()]
    seen: set[str] = set()
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo += sorted(_imports(f) - seen)
    _CLOSURES[prefixes] = frozenset(seen)
    return _CLOSURES[prefixes]


def changed_files(rep: dict) -> list[str]:
    """Source files the record's numbers depend on that differ from (or are missing in) the checkout.

    With ``modules_used`` (the modules the run imported, recorded at its end) those are the dependencies, less
    the presentation modules and the plugin modules that the participating plugins do not reach
    (:func:`plugin_closure`); without it (older records), every computational module of the framework and the
    plugin modules of :func:`plugin_closure`, including files added since."""
    code = rep.get("code") or {}
    files = code.get("files") or {}
    if not files:
        return ["(the record has no per-file code fingerprint)"]
    now = current_files()
    used = rep.get("modules_used")
    if used is not None:
        # the framework modules it imported, and of the plugin modules, those the participating plugins reach
        deps = {k for k in used if k.startswith("more_framework/") and not _presentation(k)}
        deps |= {k for k in used if k.startswith("plugins/") and depends_on(k, code)}
        if not any(k.startswith("plugins/") for k in used):
            # a run whose plugins were imported from another checkout (a worktree sharing an editable install)
            # listed none: the modules of the built-in plugins that took part stand for them
            deps |= {k for k in set(files) | set(now) if k.startswith("plugins/") and depends_on(k, code)}
        return sorted(k for k in deps if files.get(k) != now.get(k))
    then = {k: v for k, v in files.items() if depends_on(k, code)}
    now = {k: v for k, v in now.items() if depends_on(k, code)}
    return sorted(k for k in set(then) | set(now) if then.get(k) != now.get(k))


def _presentation(path: str) -> bool:
    return any(path == x or (x.endswith("/") and path.startswith(x)) for x in PRESENTATION)


def code_cell(rep: dict | None, notes: list[str], label: str) -> str:
    """``abc1234``, ``+dirty`` if the tree was dirty at the run's start, ``†`` if code changed since (a note
    names the files), ``§`` if its command now resolves to another spec (a note names the fields), ``‡`` if its
    spec now names another base checkpoint (a note names both)."""
    if rep is None:
        return ""
    code = rep.get("code") or {}
    commit = (code.get("git_commit") or "unknown")[:7]
    cell = commit + (" (dirty tree)" if dirty_code_files(code) else "")
    changed = changed_files(rep)
    if changed:
        cell += " †"
        shown = ", ".join(changed[:6]) + (f" and {len(changed) - 6} more" if len(changed) > 6 else "")
        notes.append(f"† {label}: ran on {commit}; its code has changed since in {shown}.")
    drift = spec_now(rep)
    if drift:
        cell += " §"
        shown = "; ".join(drift[:4]) + (f"; and {len(drift) - 4} more" if len(drift) > 4 else "")
        notes.append(f"§ {label}: its command now resolves to another spec ({shown}); a re-run gives that one.")
    moved = base_now(rep)
    if moved:
        cell += " ‡"
        notes.append(f"‡ {label}: its run loaded the base {rep['base']['checkpoint']}; {moved[0]} now names {moved[1]} "
                     "(a re-run uses that one).")
    return cell


def dirty_code_files(code: dict) -> list[str]:
    """The changed tracked files of a record's checkout that are code. Records made before the fingerprint left
    outputs out (``OUTPUT_PATHS``) list result files too, and cut the first character of the first path: a path
    that lies under an output folder, so cut or not, is not code."""
    if not code.get("git_dirty"):
        return []
    files = code.get("git_dirty_files")
    if files is None:
        return ["(not listed)"]
    outputs = ("results/", "docs/", "README.md", "/evaluations/")
    return [f for f in files if not any(o in f for o in outputs)]


def rate(k: int, n: int, digits: int = 1) -> str:
    """``92.3 (88.1-95.2)``: the rate in percent with its 95 % Wilson interval (``digits`` decimals; ``-`` for
    no trials)."""
    if not n:
        return "-"
    lo, hi = wilson_interval(k, n)
    return f"{100.0 * k / n:.{digits}f} ({lo:.{digits}f}-{hi:.{digits}f})"


def minutes(seconds: float | None) -> str:
    if seconds is None:
        return ""
    return f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"
