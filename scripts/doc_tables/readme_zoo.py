"""README.md's result block and docs/zoo.md's entries and evaluations, from records and the zoo's provenance."""

from __future__ import annotations

from pathlib import Path

from record_tables import code_cell, minutes, rate, report

from doc_tables.results_rows import NOPUB, run_report

ROOT = Path(__file__).resolve().parent.parent.parent


#: the record of the README's first command (`more apply`, the knife-handover spec)
README_RECORD = "readme_knife_handover"
README_CMD = f"more apply specs/knife_handover.yaml {NOPUB}"


def readme_block() -> str:
    r = report(README_RECORD)
    if r is None:
        return (f"The result of this command has no committed record yet (`{README_CMD} --record {README_RECORD}` "
                "makes it).")
    rr = run_report(r)
    t = rr.targets[0]
    b, e = t.base, t.edited
    notes: list[str] = []
    code = code_cell(r, notes, "this run")
    same = ((rr.latency.architecture if rr.latency else None) or {}).get("same_network")
    cost = ("at the base policy's inference cost (the same network, the same FLOPs per action chunk)" if same
            else "(the edited network differs from the base's: see the report)")
    text = (f"The result, from the committed record `results/records/{README_RECORD}.json` (commit {code}, "
            f"{b.n} new knife positions, {minutes(rr.timing.get('total_s'))} on "
            f"{rr.environment.get('cpus', '?')} CPU cores): {t.label.replace('_', '-')} in "
            f"{rate(b.completed_in_target, b.n)} % of the original policy's rollouts and "
            f"{rate(e.completed_in_target, e.n)} % of the edited policy's, task completion "
            f"{rate(b.completed, b.n)} % -> {rate(e.completed, e.n)} % (95 % Wilson intervals), {cost}.")
    return text + ("\n\n" + "\n".join(notes) if notes else "")


def zoo_block() -> str:
    """Every shipped entry with its recorded evaluations (`more zoo evaluate`), checked against the entry."""
    from more_framework.zoo.store import ZooStore

    store = ZooStore(ROOT / "zoo")
    # the record of each `more zoo evaluate --record` run holds the modules it imported: the precise staleness check
    used = {}
    for f in sorted((ROOT / "results" / "records").glob("*.json")):
        rec = report(f.stem) or {}
        if "zoo_evaluation" in rec and "modules_used" in rec:
            used[(rec["entry"], rec["zoo_evaluation"]["id"])] = rec["modules_used"]
    lines = ["| reference | kind | evaluation | rollouts | TCR (95 % CI) | modes of the rollouts | SR per single "
             "mode | code |", "|---|---|---|---|---|---|---|---|"]
    notes: list[str] = []
    for entry in store.list():
        kind = entry.provenance.get("kind", "?")
        evals = [x for x in store.evaluations(entry)]
        if not evals:
            lines.append(f"| `{entry.ref}` | {kind} | none recorded | | | | | |")
        for x in evals:
            if not x["ok"]:
                lines.append(f"| `{entry.ref}` | {kind} | `{x['id']}`: **{x['problem']}** | | | | | |")
                continue
            ev = dict(x["evaluation"])
            if (entry.ref, x["id"]) in used:
                ev.setdefault("modules_used", used[(entry.ref, x["id"])])
            modes = ", ".join(f"{m} {c}" for m, c in sorted(ev["modes"].items()))
            srs = ", ".join(f"{k} {_target_sr(v)}" for k, v in ev["targets"].items())
            lines.append(f"| `{entry.ref}` | {kind} | `{x['id']}` | {ev['n']} | {rate(ev['completed'], ev['n'])} "
                         f"| {modes} | {srs} | {code_cell(ev, notes, entry.ref + ' ' + x['id'])} |")
    return "\n".join(lines + ([""] + list(dict.fromkeys(notes)) if notes else []))


def _target_sr(v: dict) -> str:
    """A single-mode SR with its 95 % interval where the evaluation kept its counts (all do since they were added)."""
    if v.get("completed_in_target") is not None and v.get("n"):
        return rate(v["completed_in_target"], v["n"], 0)
    return f"{v['sr']:.0f} (no counts)"


def _command_of(prov: dict) -> str:
    """The command that made an entry, from its provenance (``more ...`` without the interpreter's path)."""
    argv = list((prov.get("environment") or {}).get("argv") or [])
    if not argv:
        return ""
    argv[0] = Path(argv[0]).name
    return "`" + " ".join(argv) + "`"


def _parameters(entry) -> str:
    """The entry's parameter count from its safetensors headers (no weights read)."""
    from more_framework.inspect import read_weights_header

    n = sum(t.numel for t in read_weights_header(entry.path)[0].values())
    return f"{n / 1e6:.2f} M" if n else ""


def _code_of(prov: dict) -> str:
    """The commit the entry's provenance names and when its fingerprint was taken."""
    code = prov.get("code") or {}
    commit = (code.get("git_commit") or "unknown")[:7]
    dirty = " (dirty tree)" if code.get("git_dirty") else ""
    if "files" not in code:  # entries published before fingerprints had one digest per file (and were taken at start)
        return f"{commit}{dirty} (old format: the commit only)"
    return f"{commit}{dirty} (at the run's start)"


def entries_block() -> str:
    """Every shipped entry: kind, what it is (its spec's description), size, the command and code that made it,
    and which of the repository's specs use it, all read from the store and the specs."""
    from omegaconf import OmegaConf

    from more_framework.zoo.store import ZooStore

    uses: dict[str, list[str]] = {}
    for spec in sorted((ROOT / "specs").glob("*.yaml")):
        ckpt = str(OmegaConf.select(OmegaConf.load(spec), "policy.checkpoint") or "")
        if ckpt.startswith("zoo:"):
            uses.setdefault(ckpt.removeprefix("zoo:"), []).append(f"`specs/{spec.name}`")
    lines = ["| reference | kind | what | parameters | made by | code | used by |", "|---|---|---|---|---|---|---|"]
    for entry in ZooStore(ROOT / "zoo").list():
        prov = entry.provenance
        what = ((prov.get("spec") or {}).get("description") or "").replace("|", "/")
        parent = (prov.get("parent") or {}).get("ref")
        what += f" (edit of `{parent}`)" if parent else ""
        lines.append(f"| `{entry.ref}` | {prov.get('kind', '?')} | {what} | {_parameters(entry)} | "
                     f"{_command_of(prov)} | {_code_of(prov)} | {', '.join(uses.get(entry.ref, [])) or '-'} |")
    return "\n".join(lines)
