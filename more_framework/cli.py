"""The ``more`` command line."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import typer
from rich.table import Table

from .progress import console

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="more: behaviour uncloning of robot policies with MoRE (Mode Redirection).")
spec_app = typer.Typer(no_args_is_help=True, help="Validate edit specs and show their schema.")
zoo_app = typer.Typer(no_args_is_help=True, help="List, inspect and export checkpoints of the zoo.")
app.add_typer(spec_app, name="spec")
app.add_typer(zoo_app, name="zoo")

#: the spec `more apply` runs when it is given none
DEFAULT_SPEC = "specs/knife_handover.yaml"

def _errors() -> tuple:
    """Exceptions that are the user's to act on: shown as one message, without a traceback."""
    from .plugin_api.manager import PluginError
    from .spec.loader import SpecError
    from .zoo.store import ZooError

    return (SpecError, PluginError, ZooError, FileNotFoundError, ValueError)


def _fail(err: Exception) -> None:
    console.print(f"[bold red]error:[/bold red] {err}", highlight=False)
    raise typer.Exit(2)


def _check_record(name: str | None, overwrite: bool) -> None:
    """Before any work: the record can be written (no record of that name, unless --overwrite-record)."""
    if name is not None:
        from .records import check_writable

        check_writable(name, overwrite=overwrite)


def _write_record(report: dict, kind: str, name: str | None, overwrite: bool) -> None:
    if name is not None:
        from .records import write_record

        console.print(f"record: {write_record(report, kind, name, overwrite=overwrite)}")


def _default_spec() -> Path:
    from .resolve import find_path

    return find_path(DEFAULT_SPEC)


@app.command()
def apply(
    spec: str | None = typer.Argument(None, help=f"edit spec (YAML); default: {DEFAULT_SPEC}"),
    overrides: list[str] | None = typer.Argument(None, help="key.path=value overrides"),
    record: str | None = typer.Option(None, "--record", help="also write the run's record to "
                                      "results/records/NAME.json (the results tables read these)"),
    overwrite_record: bool = typer.Option(False, "--overwrite-record", help="replace an existing record NAME"),
):
    """Run a MoRE edit: classifier -> gated edit -> closed-loop evaluation -> zoo + report."""
    from .engine import run_spec
    from .spec.loader import load_spec

    overrides = list(overrides or [])
    if spec is not None and "=" in spec and not spec.endswith((".yaml", ".yml")):
        overrides.insert(0, spec)
        spec = None
    path = Path(spec) if spec else _default_spec()
    try:
        s = load_spec(path, overrides)
        _check_record(record, overwrite_record)
        result = run_spec(s, source=str(path))
        _write_record(result.report, "apply", record, overwrite_record)
    except _errors() as e:
        _fail(e)
    _print_summary(result.report)
    console.print(f"report (markdown): {result.report_md}")
    console.print(f"report (json):     {result.report_json}")
    print(f"REPORT_MD={result.report_md}")
    print(f"REPORT_JSON={result.report_json}")


def _print_summary(report: dict) -> None:
    t = Table(title=f"{report['name']}: SR / TCR (%, 95 % Wilson interval)")
    for c in ("target S", "base SR", "base TCR", f"{report['method']} SR", f"{report['method']} TCR", "rollouts",
              "zoo entry"):
        t.add_column(c)

    def ci(row: dict, key: str) -> str:
        lo, hi = row.get(f"{key}_ci95") or (float("nan"), float("nan"))
        return f"{row[key]:.1f} [{lo:.0f}, {hi:.0f}]"

    for row in report["targets"]:
        b, e = row["base"], row["edited"]
        t.add_row(row["label"], ci(b, "sr"), ci(b, "tcr"), ci(e, "sr"), ci(e, "tcr"), f"{b['n']} / {e['n']}",
                  row.get("zoo_entry") or "-")
    console.print(t)
    lat = report.get("latency")
    if lat:
        cpu = f", CPU time {lat['cpu_ratio']:.3f}" if "cpu_ratio" in lat else ""
        console.print(f"inference latency edited/base: {lat['ratio']:.3f}{cpu} "
                      f"({lat['edited_ms']:.2f} ms vs {lat['base_ms']:.2f} ms)")


@app.command()
def compare(
    spec: str = typer.Argument(..., help="edit spec (YAML): task, base policy, data, targets, evaluation"),
    overrides: list[str] | None = typer.Argument(None, help="key.path=value overrides"),
    methods: str = typer.Option("more,cpl,dynaguide", help="comma-separated method plugins"),
    publish: bool = typer.Option(False, help="publish edited policies to the zoo"),
    option: list[str] | None = typer.Option(None, "--option", "-o",
                                            help="METHOD.KEY=VALUE method option, repeatable (YAML values)"),
    record: str | None = typer.Option(None, "--record", help="also write the run's record to "
                                      "results/records/NAME.json (the results tables read these)"),
    overwrite_record: bool = typer.Option(False, "--overwrite-record", help="replace an existing record NAME"),
):
    """Run several edit methods on the same data and seeds; one table (SR/TCR, latency, edit time) + plot."""
    import yaml

    from .compare import compare_methods
    from .spec.loader import load_spec

    try:
        opts: dict[str, dict] = {}
        for item in option or []:
            key, eq, value = item.partition("=")
            m, dot, k = key.partition(".")
            if not (eq and dot and m and k):
                raise ValueError(f"--option takes METHOD.KEY=VALUE, got {item!r}")
            opts.setdefault(m, {})[k] = yaml.safe_load(value)
        s = load_spec(Path(spec), list(overrides or []))
        _check_record(record, overwrite_record)
        rep = compare_methods(s, [m.strip() for m in methods.split(",") if m.strip()], source=spec,
                              method_options=opts, publish=publish)
        _write_record(rep, "compare", record, overwrite_record)
    except _errors() as e:
        _fail(e)
    t = Table(title=f"{rep['name']}: method comparison")
    for c in ("method", "kind", "SR avg/max", "TCR avg/max", "latency vs base", "edit s/target"):
        t.add_column(c)
    for r in rep["rows"]:
        t.add_row(r["method"], r["kind"], f"{r['sr']['avg']:.1f} / {r['sr']['max']:.1f}",
                  f"{r['tcr']['avg']:.1f} / {r['tcr']['max']:.1f}",
                  "-" if r["latency_ratio"] is None else f"{r['latency_ratio']:.2f}x", f"{r['edit_s_per_target']:.0f}")
    console.print(t)
    print(f"COMPARE_MD={rep['paths']['markdown']}")
    print(f"COMPARE_JSON={rep['paths']['json']}")


@app.command()
def train(
    spec: str = typer.Argument(..., help="training spec (YAML)"),
    overrides: list[str] | None = typer.Argument(None, help="key.path=value overrides"),
    record: str | None = typer.Option(None, "--record", help="also write the run's record to "
                                      "results/records/NAME.json (the results tables read these)"),
    overwrite_record: bool = typer.Option(False, "--overwrite-record", help="replace an existing record NAME"),
):
    """Train a policy from demonstrations (a base policy, or a filtered-retrain reference with keep_modes)."""
    from .spec.loader import load_yaml_model
    from .spec.train_schema import TrainSpec
    from .training.run import run_training

    try:
        s = load_yaml_model(Path(spec), TrainSpec, list(overrides or []))
        _check_record(record, overwrite_record)
        rep = run_training(s, source=spec)
        _write_record(rep, "train", record, overwrite_record)
    except _errors() as e:
        _fail(e)


@app.command()
def demos(
    task: str = typer.Argument(..., help="task plugin name"),
    out: Path = typer.Option(..., "--out", help="dataset directory to write"),
    per_mode: list[str] = typer.Option(..., "--per-mode", help="MODE=N, repeatable"),
    seed: int = typer.Option(0, help="seed of the reset draws"),
    split: str = typer.Option("demo", help="reset distribution"),
):
    """Generate scripted demonstrations with per-episode mode annotations."""
    from .data.demos import generate_demos
    from .data.episodes import save_episodes
    from .plugin_api.manager import default_registry

    try:
        t = default_registry().create("task", task)
        counts = {}
        for item in per_mode:
            m, _, n = item.partition("=")
            if not n.isdigit():
                raise ValueError(f"--per-mode takes MODE=N, got {item!r}")
            counts[m] = int(n)
        eps, stats = generate_demos(t, counts, seed=seed, split=split)
        save_episodes(eps, out, task=t.name, modes=list(t.modes),
                      info={"generator": "scripted expert", "seed": seed, "split": split, "stats": stats,
                            "command": " ".join(sys.argv)})
    except _errors() as e:
        _fail(e)
    console.print(f"wrote {len(eps)} episodes to {out} ({stats})")


@app.command()
def plugins():
    """List every installed plugin with its kind and the package that provides it."""
    from .plugin_api.manager import default_registry

    reg = default_registry()
    t = Table(title="installed more plugins")
    for c in ("kind", "name", "provided by", "description"):
        t.add_column(c)
    for info in reg.all():
        t.add_row(info.kind, info.name, f"{info.provider} {info.version}".strip(), info.doc)
    console.print(t)


@spec_app.command("validate")
def spec_validate(spec: str, overrides: list[str] | None = typer.Argument(None)):
    """Check a spec: schema, plugins, modes, base checkpoint, data (no work is done)."""
    from .resolve import resolve_spec
    from .spec.loader import load_spec

    try:
        s = load_spec(Path(spec), list(overrides or []))
        r = resolve_spec(s, source=spec)
    except _errors() as e:
        _fail(e)
    console.print(f"[green]ok[/green] {spec}: task {r.task.name}, backbone {r.backbone.name}, "
                  f"features {r.extractor.name}, labeler {r.labeler.name}, targets "
                  + ", ".join("{" + ", ".join(t) + "}" for t in s.target_sets()))


@spec_app.command("schema")
def spec_schema():
    """Print the JSON schema of edit specs."""
    from .spec.schema import EditSpec

    print(json.dumps(EditSpec.model_json_schema(), indent=2))


def _zoo(root: str | None):
    from .resolve import find_path
    from .zoo.store import ZooStore

    return ZooStore(find_path(root or os.environ.get("MORE_ZOO", "zoo")))


@zoo_app.command("list")
def zoo_list(zoo: str | None = typer.Option(None, help="zoo root (default ./zoo or $MORE_ZOO)")):
    """List zoo entries."""
    store = _zoo(zoo)
    t = Table(title=f"zoo {store.root}")
    for c in ("entry", "kind", "backbone", "parent", "SR / TCR", "created"):
        t.add_column(c)
    for e in store.list():
        p = e.provenance
        m = p.get("metrics", {})
        sr = m.get("sr")
        sr = sr.get("avg") if isinstance(sr, dict) else sr
        perf = f"{sr:.1f} / {m['tcr']:.1f}" if sr is not None and m.get("tcr") is not None else "-"
        parent = (p.get("parent") or {}).get("ref", "-") if isinstance(p.get("parent"), dict) else "-"
        t.add_row(e.ref, p.get("kind", "?"), p.get("backbone", "?"), parent, perf, p.get("created", "?"))
    console.print(t)


@zoo_app.command("show")
def zoo_show(ref: str, zoo: str | None = typer.Option(None)):
    """Show an entry's provenance (after verifying its checksums)."""
    try:
        e = _zoo(zoo).resolve(ref)
    except _errors() as err:
        _fail(err)
    print(json.dumps({"ref": e.ref, "path": str(e.path), "digest": e.digest, "files": e.manifest["files"],
                      "provenance": e.provenance}, indent=2))


@zoo_app.command("evaluate")
def zoo_evaluate(
    ref: str,
    zoo: str | None = typer.Option(None, help="zoo root (default ./zoo or $MORE_ZOO)"),
    split: str = typer.Option("eval", help="the task's reset distribution"),
    seeds: int = typer.Option(50, help="held-out initial states"),
    seed_start: int = typer.Option(100_000, help="first reset seed"),
    sample_seed: int = typer.Option(0, help="seed of the policy's sampling noise"),
    record: str | None = typer.Option(None, "--record", help="also write results/records/NAME.json"),
    overwrite_record: bool = typer.Option(False, "--overwrite-record", help="replace an existing record NAME"),
):
    """Evaluate an entry closed-loop on its task; the result is added beside the entry as a new checksummed
    evaluation (the entry itself is never modified)."""
    from .eval.zoo_evaluate import evaluate_entry

    try:
        _check_record(record, overwrite_record)
        rep = evaluate_entry(_zoo(zoo), ref, split=split, seeds=seeds, seed_start=seed_start,
                             sample_seed=sample_seed)
        _write_record(rep, "zoo_evaluate", record, overwrite_record)
    except _errors() as err:
        _fail(err)
    lo, hi = rep["tcr_ci95"]
    console.print(f"{rep['entry']} on {split} ({rep['n']} rollouts): TCR {rep['tcr']:.1f} [{lo:.1f}, {hi:.1f}], "
                  f"modes {rep['modes']}; SR per target "
                  + ", ".join(f"{k} {v['sr']:.1f}" for k, v in rep["targets"].items()))


@zoo_app.command("fetch")
def zoo_fetch(ref: str, dest: Path, zoo: str | None = typer.Option(None)):
    """Export a verified entry to DEST, ready to deploy with its backbone alone."""
    try:
        d = _zoo(zoo).fetch(ref, dest)
    except _errors() as err:
        _fail(err)
    console.print(f"exported {ref} to {d}")


def main():
    app()


if __name__ == "__main__":
    main()
