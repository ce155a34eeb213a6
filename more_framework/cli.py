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
dataset_app = typer.Typer(no_args_is_help=True, help="Verify and seal demonstration datasets.")
app.add_typer(spec_app, name="spec")
app.add_typer(zoo_app, name="zoo")
app.add_typer(dataset_app, name="dataset")

#: the spec `more apply` runs when it is given none
DEFAULT_SPEC = "specs/knife_handover.yaml"

def _errors() -> tuple:
    """Exceptions that are the user's to act on: shown as one message, without a traceback."""
    from .plugin_api.manager import PluginError
    from .spec.loader import SpecError
    from .zoo.store import ZooError

    return (SpecError, PluginError, ZooError, FileNotFoundError, ValueError)


def _fail(err: Exception) -> None:
    from rich.markup import escape

    console.print(f"[bold red]error:[/bold red] {escape(str(err))}", highlight=False)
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
    overwrite: bool = typer.Option(False, "--overwrite", help="run even if output_dir holds an earlier run's "
                                   "report (moved to output_dir/superseded/; same as overwrite=true)"),
):
    """Run the spec's edit method (MoRE unless method.name says otherwise) on every target -> closed-loop
    evaluation -> zoo + report."""
    from .engine import run_spec
    from .spec.loader import load_spec

    overrides = list(overrides or [])
    if spec is not None and "=" in spec and not spec.endswith((".yaml", ".yml")):
        overrides.insert(0, spec)
        spec = None
    if overwrite:
        overrides.append("overwrite=true")
    path = Path(spec) if spec else _default_spec()
    try:
        s = load_spec(path, overrides)
        _check_record(record, overwrite_record)
        result = run_spec(s, source=str(path))
        offline = getattr(result.report, "kind", None) == "offline"
        _write_record(result.report.to_dict(), "offline" if offline else "apply", record, overwrite_record)
    except _errors() as e:
        _fail(e)
    if offline:
        _print_offline_summary(result.report)
    else:
        _print_summary(result.report)
    console.print(f"report (markdown): {result.report_md}")
    console.print(f"report (json):     {result.report_json}")
    print(f"REPORT_MD={result.report_md}")
    print(f"REPORT_JSON={result.report_json}")


def _print_offline_summary(report) -> None:
    """An offline run's open-loop estimates per target (first training seed), said to be open-loop."""
    t = Table(title=f"{report.name}: OPEN-LOOP estimates on the held-out editing episodes (no rollout was run)")
    for c in ("target S", "view", "undesired windows in S: base -> edited", "desired kept",
              "initial states in S: base -> edited", "retain loss", "zoo entry"):
        t.add_column(c)
    for row in report.targets:
        for s in row.per_seed[:1]:
            sc = s["scores"]
            view = sc["views"][0]
            b, e = sc[view]["base"], sc[view]["edited"]
            rate = lambda x: f"{x['rate']:.1f} %" if x.get("n") else "-"  # noqa: E731
            ratio = sc["retain"].get("ratio")
            ini = sc.get("initial") or {}
            initial = f"{ini['base']['share']:.1f} % -> {ini['edited']['share']:.1f} %" if ini.get("episodes") else "-"
            t.add_row(row.label, view, f"{rate(b['redirected_windows'])} -> {rate(e['redirected_windows'])}",
                      rate(e["kept_windows"]), initial, "-" if ratio is None else f"x{ratio:.3f}",
                      row.zoo_entry or "-")
    console.print(t)
    console.print(report.note, highlight=False)


def _print_summary(report) -> None:
    """The run's SR / TCR per target and its latency ratio, read through the report model."""
    from .report.model import RunReport

    r = report if isinstance(report, RunReport) else RunReport.model_validate(report)
    t = Table(title=f"{r.name}: SR / TCR (%, 95 % Wilson interval)")
    for c in ("target S", "base SR", "base TCR", f"{r.method} SR", f"{r.method} TCR", "rollouts", "zoo entry"):
        t.add_column(c)

    def ci(row, key: str) -> str:
        lo, hi = row.get(f"{key}_ci95") or (float("nan"), float("nan"))
        return f"{row[key]:.1f} [{lo:.0f}, {hi:.0f}]"

    for row in r.targets:
        b, e = row.base, row.edited
        t.add_row(row.label, ci(b, "sr"), ci(b, "tcr"), ci(e, "sr"), ci(e, "tcr"), f"{b.n} / {e.n}",
                  row.zoo_entry or "-")
    console.print(t)
    wide = [row for row in r.targets if row.base_robust is not None and row.edited_robust is not None]
    if wide:
        w = Table(title=f"on the wider starts ({(r.eval.robustness or {}).get('split', '?')}): SR / TCR")
        for c in ("target S", "base SR", "base TCR", f"{r.method} SR", f"{r.method} TCR", "rollouts"):
            w.add_column(c)
        for row in wide:
            b, e = row.base_robust, row.edited_robust
            w.add_row(row.label, ci(b, "sr"), ci(b, "tcr"), ci(e, "sr"), ci(e, "tcr"), f"{b.n} / {e.n}")
        console.print(w)
    lat = r.latency
    if lat and lat.ratio is not None:
        cpu = f", CPU time {lat.cpu_ratio:.3f}" if lat.cpu_ratio is not None else ""
        console.print(f"inference latency edited/base: {lat.ratio:.3f}{cpu} "
                      f"({lat.edited_ms:.2f} ms vs {lat.base_ms:.2f} ms)")


@app.command()
def compare(
    spec: str = typer.Argument(..., help="edit spec (YAML): task, base policy, data, targets, evaluation"),
    overrides: list[str] | None = typer.Argument(None, help="key.path=value overrides"),
    methods: str = typer.Option("more,cpl,dynaguide", help="comma-separated method plugins"),
    publish: bool = typer.Option(False, help="publish edited policies to the zoo"),
    option: list[str] | None = typer.Option(None, "--option", "-o",
                                            help="METHOD.KEY=VALUE method option, repeatable (YAML values; checked by "
                                                 "the method's options model, docs/spec.md)"),
    record: str | None = typer.Option(None, "--record", help="also write the run's record to "
                                      "results/records/NAME.json (the results tables read these)"),
    overwrite_record: bool = typer.Option(False, "--overwrite-record", help="replace an existing record NAME"),
):
    """Run several edit methods on the same data and seeds; one table (SR/TCR, latency, edit time) + plot."""
    from .compare import compare_methods, parse_method_options
    from .spec.loader import load_spec

    try:
        opts = parse_method_options(list(option or []))
        s = load_spec(Path(spec), list(overrides or []))
        _check_record(record, overwrite_record)
        rep = compare_methods(s, [m.strip() for m in methods.split(",") if m.strip()], source=spec,
                              method_options=opts, publish=publish)
        _write_record(rep.to_dict(), "compare", record, overwrite_record)
    except _errors() as e:
        _fail(e)
    t = Table(title=f"{rep.name}: method comparison")
    for c in ("method", "kind", "SR avg/max", "TCR avg/max", "latency vs base", "edit s/target"):
        t.add_column(c)
    for r in rep.rows:
        t.add_row(r.method, r.kind, f"{r.sr.avg:.1f} / {r.sr.max:.1f}", f"{r.tcr.avg:.1f} / {r.tcr.max:.1f}",
                  "-" if r.latency_ratio is None else f"{r.latency_ratio:.2f}x", f"{r.edit_s_per_target:.0f}")
    console.print(t)
    print(f"COMPARE_MD={rep.paths['markdown']}")
    print(f"COMPARE_JSON={rep.paths['json']}")


@app.command()
def train(
    spec: str = typer.Argument(..., help="training spec (YAML)"),
    overrides: list[str] | None = typer.Argument(None, help="key.path=value overrides"),
    record: str | None = typer.Option(None, "--record", help="also write the run's record to "
                                      "results/records/NAME.json (the results tables read these)"),
    overwrite_record: bool = typer.Option(False, "--overwrite-record", help="replace an existing record NAME"),
    show_recipe: bool = typer.Option(False, "--show-recipe", help="print the resolved training recipe, with "
                                     "where each value comes from, and stop (no training)"),
):
    """Train a policy from demonstrations (a base policy, or a filtered-retrain reference with keep_modes).

    The training recipe: the spec's `training` keys (steps, batch_size, lr, weight_decay, betas, warmup_steps,
    ema_power, ema_max_decay, checkpoint_every, log_every; an unknown or ill-typed key is a spec error) over the
    backbone's default_training() over the framework defaults (Diffusion Policy's recipe: a backbone that does
    not name warm-up or EMA gets them). Every run prints the resolved recipe with the source of each value
    (--show-recipe prints it alone); docs/spec.md describes each key. Away from a terminal, progress is written
    as a line every MORE_PROGRESS_INTERVAL seconds (default 30); MORE_PROGRESS=0 turns it off.
    """
    from .spec.loader import load_yaml_model
    from .spec.train_schema import TrainSpec
    from .training.run import run_training

    try:
        s = load_yaml_model(Path(spec), TrainSpec, list(overrides or []))
        if show_recipe:
            from .plugin_api.manager import default_registry
            from .training.run import training_recipe

            backbone = default_registry().create("backbone", s.backbone.name)  # a PluginError is shown as is
            resolved = training_recipe(s, backbone, spec)
            console.print(f"recipe of {s.name} (backbone {backbone.name}):\n" + "\n".join(resolved.lines()),
                          highlight=False, markup=False)
            return
        _check_record(record, overwrite_record)
        rep = run_training(s, source=spec)
        _write_record(rep, "train", record, overwrite_record)
    except _errors() as e:
        _fail(e)


@app.command()
def sweep(
    file: Path = typer.Argument(..., help="sweep file (YAML): cells of apply / compare / train, docs/sweeps.md"),
    address: str | None = typer.Option(None, "--address", help="an existing Ray cluster (ray://HOST:PORT or "
                                       "HOST:PORT); default: a local Ray instance started for the sweep"),
    workers: int | None = typer.Option(None, "--workers", min=1, help="CPUs of the local Ray instance (default: "
                                       "all); cells run in parallel as CPUs allow"),
    cpus_per_cell: int = typer.Option(1, "--cpus-per-cell", min=1, help="CPUs (and torch threads) of each cell"),
    retries: int = typer.Option(1, "--retries", min=0, help="runs again a cell that fails (and a worker that dies) "
                                "up to this many times"),
    only: list[str] | None = typer.Option(None, "--only", help="run only this cell (record name), repeatable"),
    overwrite_record: bool = typer.Option(False, "--overwrite-record", help="run cells whose record exists and "
                                          "replace it (without it they are skipped)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="as `more apply --overwrite` for every apply and "
                                   "compare cell"),
    records: str | None = typer.Option(None, "--records", help="the records folder (default results/records)"),
    logs: str | None = typer.Option(None, "--logs", help="folder of the cells' logs (default runs/sweeps/FILE)"),
    dry_run: bool = typer.Option(False, "--dry-run", help="check the cells and print each one's serial command; "
                                 "run nothing"),
):
    """Run a grid of `more apply` / `more compare` / `more train` cells as Ray tasks; each cell's record is written
    as it finishes (results/records/NAME.json, as its serial command's --record), then the merged table."""
    from .sweep.plan import check_cells, load_sweep, select

    if address is None and cpus_per_cell > (workers or os.cpu_count() or 1):
        _fail(ValueError(f"--cpus-per-cell {cpus_per_cell} is more than the local Ray instance's "
                         f"{workers or os.cpu_count()} CPUs (--workers): no cell could ever start"))
    try:
        cells = select(load_sweep(file), only)
        problems = check_cells(cells, records, overwrite=overwrite_record, overwrite_outputs=overwrite)
    except _errors() as e:
        _fail(e)
    if problems:
        _fail(ValueError(f"{file}: {len(problems)} cell(s) cannot run; nothing was started:\n  - "
                         + "\n  - ".join(problems)))
    if dry_run:
        for c in cells:
            state = " (record exists: skipped)" if c.done else (" (re-run: overwrite=true)" if c.rerun else "")
            print(f"{c.name}{state}: {c.command}")
        return
    from .sweep.ray_runner import run_sweep
    from .sweep.table import failures, merged_table

    done = sum(c.done for c in cells)
    console.print(f"{file}: {len(cells)} cells, {len(cells) - done} to run, {done} with their record already there",
                  highlight=False, markup=False)

    try:
        outcomes = run_sweep(cells, address=address, workers=workers, cpus_per_cell=cpus_per_cell, retries=retries,
                             records=records, overwrite_record=overwrite_record,
                             log_dir=logs or Path("runs") / "sweeps" / file.stem,
                             say=lambda m: console.print(m, highlight=False, markup=False))
    except (RuntimeError, ConnectionError) as e:  # Ray not installed, or the cluster cannot be reached
        _fail(e)
    console.print(merged_table(outcomes, title=file.stem))
    bad = failures(outcomes)
    if bad:
        console.print(f"[bold red]{len(bad)} of {len(outcomes)} cells did not finish[/bold red]:", highlight=False)
        for line in bad:
            console.print(f"  - {line}", highlight=False, markup=False)
        raise typer.Exit(1)


@app.command()
def tune(
    spec: Path = typer.Argument(..., help="edit spec (YAML) whose MoRE edit settings are chosen"),
    overrides: list[str] | None = typer.Argument(None, help="key.path=value overrides of the spec"),
    grid: list[str] = typer.Option(..., "--grid", help="an edit field and its candidate values, "
                                   "edit.FIELD=V1,V2,... (repeatable: every combination is a candidate)"),
    seeds: list[int] | None = typer.Option(None, "--seed", help="training seed to tune on (repeatable; default: "
                                           "the spec's first eval.training_seeds)"),
    share: float = typer.Option(0.9, "--share", min=0.0, max=1.0, help="share (0 < share <= 1) of the way from the "
                                "base's held-out redirect to the grid's largest a candidate must reach to be eligible"),
    draws: int = typer.Option(4, "--draws", min=1, help="noise draws per held-out window when scoring"),
    score: str = typer.Option("windows", "--score", help="the redirect score R: windows (held-out undesired-mode "
                              "windows' features) or initial (sampled chunks at the held-out initial states, the "
                              "offline estimate that tracks closed-loop SR, docs/evaluation.md)"),
    record: str | None = typer.Option(None, "--record", help="also write the result to results/records/NAME.json"),
    overwrite_record: bool = typer.Option(False, "--overwrite-record", help="replace an existing record NAME"),
):
    """Choose MoRE's edit settings (e.g. gamma, the anchor) from held-out editing data only: every candidate of
    the grid edits toward every target; the rule (docs/method.md) keeps the candidates that reach most of the
    grid's held-out redirect and picks the one whose held-out retain loss grew least. No simulator is used."""
    from .tune.run import parse_grid, run_tune

    try:
        g = parse_grid(grid)
        _check_record(record, overwrite_record)
        report = run_tune(spec, list(overrides or []), g, seeds=seeds, share=share, draws=draws, score=score)
        _write_record(report, "tune", record, overwrite_record)
    except _errors() as e:
        _fail(e)
    t = Table(title=f"more tune {report['name']}: held-out editing data, training seed(s) "
                    f"{', '.join(map(str, report['training_seeds']))}")
    for col in ("candidate", "redirected (held-out)", "retain loss vs base", "eligible", "chosen"):
        t.add_column(col)
    rule = report["rule"]
    for i, c in enumerate(report["candidates"]):
        t.add_row(", ".join(f"{k}={v}" for k, v in c["settings"].items()), f"{c['redirected']:.3f}",
                  f"x{c['retain_ratio']:.3f}", "yes" if i in rule["eligible"] else "no",
                  "<-" if i == report["chosen"]["index"] else "")
    console.print(t)
    console.print(f"base policy: redirected {rule['redirected_base']:.3f}; eligible from "
                  f"{rule['redirect_threshold']:.3f} ({rule['share']:.0%} of the way to the grid's largest)",
                  highlight=False)
    print("CHOSEN=" + " ".join(report["chosen"]["overrides"]))


@app.command()
def demos(
    task: str = typer.Argument(..., help="task plugin name"),
    out: Path = typer.Option(..., "--out", help="dataset directory to write"),
    per_mode: list[str] = typer.Option(..., "--per-mode", help="MODE=N, repeatable"),
    seed: int = typer.Option(0, help="seed of the reset draws"),
    split: str = typer.Option("demo", help="reset distribution"),
    overwrite: bool = typer.Option(False, "--overwrite",
                                   help="replace an existing --out directory (once the new dataset is complete)"),
):
    """Generate scripted demonstrations with per-episode mode annotations."""
    from .atomic import check_output_dir
    from .data.demos import generate_demos
    from .data.episodes import save_episodes
    from .plugin_api.manager import default_registry

    try:
        # before any demonstration is generated: never write over a directory that was not asked to be replaced
        check_output_dir(out, overwrite, allow="pass --overwrite to replace it")
        t = default_registry().create("task", task)
        counts = {}
        for item in per_mode:
            m, _, n = item.partition("=")
            if not n.isdigit():
                raise ValueError(f"--per-mode takes MODE=N, got {item!r}")
            counts[m] = int(n)
        eps, stats = generate_demos(t, counts, seed=seed, split=split)
        save_episodes(eps, out, task=t.name, modes=list(t.modes), overwrite=overwrite,
                      info={"generator": "scripted expert", "seed": seed, "split": split, "stats": stats,
                            "command": " ".join(sys.argv)})
    except _errors() as e:
        _fail(e)
    console.print(f"wrote {len(eps)} episodes to {out} ({stats})")


@dataset_app.command("seal")
def dataset_seal(path: Path = typer.Argument(..., help="dataset directory written without checksums")):
    """Add checksums to a dataset written by an older version (checksums.json beside its files, which stay
    unchanged, so its fingerprint does too): every later load verifies them."""
    from .data.episodes import seal_dataset

    try:
        written = seal_dataset(path)
    except _errors() as e:
        _fail(e)
    console.print(f"sealed {path}: {written}")


@dataset_app.command("verify")
def dataset_verify(path: Path = typer.Argument(..., help="dataset directory")):
    """Read a dataset in full and check it against its checksums (exit 2 with the reason if it does not match)."""
    import warnings

    from .data.episodes import DatasetWarning, load_episodes
    from .zoo.provenance import dataset_fingerprint

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DatasetWarning)
            eps, _ = load_episodes(path)
    except _errors() as e:
        _fail(e)
    unverified = [w for w in caught if issubclass(w.category, DatasetWarning)]
    state = f"[yellow]not verified[/yellow]: {unverified[0].message}" if unverified else "checksums match"
    console.print(f"{path}: {len(eps)} episodes, {state}; fingerprint {dataset_fingerprint(path)}", highlight=False)
    if unverified:
        raise typer.Exit(1)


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
    for b in reg.broken:
        t.add_row("[red]broken[/red]", b.source, f"{b.provider} {b.version}".strip(), f"[red]{b.reason}[/red]")
    console.print(t)
    if reg.broken:
        console.print(f"[red]{len(reg.broken)} plugin(s) could not be loaded[/red]; everything else works. Fix or "
                      "uninstall the package named above.")


@spec_app.command("validate")
def spec_validate(
    spec: str,
    overrides: list[str] | None = typer.Argument(None),
    overwrite: bool = typer.Option(False, "--overwrite", help="as `more apply --overwrite` (overwrite=true)"),
    contract: bool = typer.Option(True, "--contract/--no-contract",
                                  help="load the base policy and check the backbone and feature extractor against "
                                       "the plugin contract on a tiny batch (docs/plugins.md)"),
):
    """Check a spec as `more apply` does before any work: schema, plugins, modes, task options, the runtime
    (device, dtype, trainable parts, LoRA), base checkpoint (verified, and checked against the task: cameras, state
    and action sizes, tokenizer, statistics), data, the zoo and the entry names it publishes to, the output
    directory, and the plugin contract of the backbone and feature extractor on a tiny batch of the task's resets
    (no edit is run). Prints the memory estimate of the edit on the runtime's device in its dtype."""
    from .engine import load_policies
    from .resolve import check_outputs, resolve_spec
    from .runtime import memory_estimate
    from .spec.loader import load_spec

    try:
        s = load_spec(Path(spec), list(overrides or []) + (["overwrite=true"] if overwrite else []))
        r = resolve_spec(s, source=spec)
        check_outputs(s, source=spec)
        if contract and s.eval.mode == "offline":  # checked on recorded windows: a data-only task has no resets
            from .engine_offline import load_offline

            loaded = load_offline(r, s, spec)[0]
        else:
            loaded = load_policies(r, s, spec) if contract else None
    except _errors() as e:
        _fail(e)
    if loaded is not None:
        report = loaded.contract
        console.print("contract: " + "; ".join(report.checks + [f"skipped {x}" for x in report.skipped]),
                      highlight=False)
    console.print(memory_estimate(r, s, loaded.runtime_base if loaded is not None else None), highlight=False,
                  markup=False)
    console.print(f"[green]ok[/green] {spec}: task {r.task.name}, backbone {r.backbone.name}, "
                  f"features {r.extractor.name}, labeler {r.labeler.name}, targets "
                  + ", ".join("{" + ", ".join(t) + "}" for t in s.target_sets()))


@spec_app.command("schema")
def spec_schema():
    """Print the JSON schema of edit specs (the core and every installed method's sections)."""
    from .spec.schema import edit_spec_model

    print(json.dumps(edit_spec_model().model_json_schema(), indent=2))


def _zoo(root: str | None):
    from .zoo.store import default_store

    return default_store(root)


@zoo_app.command("list")
def zoo_list(zoo: str | None = typer.Option(None, help="zoo root (default ./zoo or $MORE_ZOO)")):
    """List zoo entries, each checked (checksums, provenance, parent digest); the kind and other metadata are
    shown as the entry's own only when it verifies. Exits with 1 if any entry fails."""
    store = _zoo(zoo)
    t = Table(title=f"zoo {store.root}")
    for c in ("entry", "status", "kind", "backbone", "parent", "SR / TCR", "created"):
        t.add_column(c, overflow="fold")
    checks = store.check()
    for c in checks:
        t.add_row(*_zoo_row(c))
    console.print(t)
    bad = [c for c in checks if not c.ok]
    if bad:
        console.print(f"[bold red]{len(bad)} of {len(checks)} entries failed verification[/bold red]; do not use "
                      "them (their metadata is shown marked unverified)", highlight=False)
        raise typer.Exit(1)


def _zoo_row(c) -> list[str]:
    """One table row: an unverified entry's kind is withheld and its other metadata marked ``(unverified)``;
    every value read from the entry is escaped (it may hold rich markup)."""
    from rich.markup import escape

    p = c.provenance if isinstance(c.provenance, dict) else {}
    mark = "" if c.ok else " (unverified)"

    def field(value) -> str:
        return escape(f"{value}{mark}" if value not in (None, "-", "?") else str(value or "?"))

    parent = p.get("parent")
    parent = parent.get("ref", "-") if isinstance(parent, dict) else "-"
    status = "[green]ok[/green]" if c.ok else f"[red]FAILED[/red]: {escape(str(c.problem))}"
    kind = escape(str(p.get("kind", "?"))) if c.ok else "-"
    return [escape(c.entry.ref), status, kind, field(p.get("backbone", "?")), field(parent),
            field(_zoo_perf(p.get("metrics"))), field(p.get("created", "?"))]


def _zoo_perf(m) -> str:
    """``SR / TCR`` from an entry's metrics ("-" when absent or malformed)."""
    try:
        sr = m.get("sr")
        sr = sr.get("avg") if isinstance(sr, dict) else sr
        return f"{float(sr):.1f} / {float(m['tcr']):.1f}" if sr is not None and m.get("tcr") is not None else "-"
    except (AttributeError, TypeError, ValueError, KeyError):
        return "-"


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


@zoo_app.command("remove")
def zoo_remove(ref: str = typer.Argument(..., help="the version to delete, ns/name@N"),
               yes: bool = typer.Option(False, "--yes", help="delete; without it, only list what would go"),
               zoo: str | None = typer.Option(None, help="zoo root (default ./zoo or $MORE_ZOO)")):
    """Delete one version of an entry and its evaluations. Without --yes it lists what would be deleted and
    deletes nothing. Refused for an entry that another entry names as its parent."""
    store = _zoo(zoo)
    try:
        entry, files = store.removal(ref)
        if yes:
            store.remove(ref)
    except _errors() as err:
        _fail(err)
    for f in files:
        print(f.relative_to(store.root))
    if not yes:
        console.print(f"{entry.ref}: {len(files)} file(s) would be deleted; pass --yes to delete them",
                      highlight=False)
        raise typer.Exit(1)
    console.print(f"removed {entry.ref} ({len(files)} file(s))", highlight=False)


@zoo_app.command("fetch")
def zoo_fetch(ref: str, dest: Path, zoo: str | None = typer.Option(None)):
    """Export a verified entry to DEST, ready to deploy with its backbone alone."""
    try:
        d = _zoo(zoo).fetch(ref, dest)
    except _errors() as err:
        _fail(err)
    console.print(f"exported {ref} to {d}")


@zoo_app.command("export")
def zoo_export(ref: str, dest: Path,
               fmt: str = typer.Option(..., "--format", help="the checkpoint layout to write: lerobot (the entry's "
                                       "backbone says which it can)"),
               option: list[str] | None = typer.Option(None, "--option", "-o", help="KEY=VALUE for the backbone's "
                                                       "export (diffusion_policy: state_dims=N)"),
               zoo: str | None = typer.Option(None)):
    """Write a verified entry into DEST as another stack's checkpoint (LeRobot's ``from_pretrained`` takes it as it
    is); DEST must be new or empty."""
    from .zoo.export import export_entry, parse_options

    try:
        d, files = export_entry(_zoo(zoo), ref, dest, fmt, parse_options(list(option or [])))
    except _errors() as err:
        _fail(err)
    console.print(f"exported {ref} as {fmt} to {d}: {', '.join(files)}")


@app.command("inspect")
def inspect_cmd(
    directory: str = typer.Argument(..., help="a checkpoint directory (ours, LeRobot or openpi), zoo:REF, or a "
                                    "LeRobotDataset root"),
    device: str = typer.Option("cuda", help="device the memory estimate is for"),
    dtype: str = typer.Option("bfloat16", help="dtype the memory estimate is for"),
    batch_size: int = typer.Option(32, help="edit batch size the activation estimate is for"),
    gradient_checkpointing: bool = typer.Option(False, help="estimate with gradient checkpointing"),
    backbone: str | None = typer.Option(None, help="backbone plugin (default: detected from the checkpoint)"),
    option: list[str] | None = typer.Option(None, "--option", "-o", help="KEY=VALUE backbone option, as a spec's "
                                            "policy.options (dotted keys, YAML values; repeatable), e.g. "
                                            "-o overrides.discrete_state_input=false -o norm_stats=assets/x"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as JSON"),
    zoo: str | None = typer.Option(None, help="zoo root for zoo:REF (default ./zoo or $MORE_ZOO)"),
):
    """Describe a checkpoint without allocating its weights: layout, backbone, dimensions, statistics and
    tokenizer found or needed, parameters, and the memory an edit needs on DEVICE in DTYPE. For a LeRobotDataset
    root: its layout, features, tasks and the columns that could hold modes (from its metadata alone)."""
    from .inspect import inspect_checkpoint

    try:
        path = _zoo(zoo).resolve(directory).path if directory.startswith("zoo:") else Path(directory)
        if not path.is_dir():
            raise FileNotFoundError(f"{directory} is not a checkpoint directory")
        if (path / "meta" / "info.json").is_file():
            return _inspect_dataset(path, as_json)
        summary = inspect_checkpoint(path, device=device, dtype=dtype, batch_size=batch_size,
                                     gradient_checkpointing=gradient_checkpointing, backbone=backbone,
                                     options=backbone_options(list(option or [])))
    except _errors() as e:
        _fail(e)
    if as_json:
        print(json.dumps(summary.to_dict(), indent=2, default=str))
    else:
        console.print(summary.format(), markup=False, highlight=False)
    if not summary.loadable:
        raise typer.Exit(1)


def backbone_options(pairs: list[str]) -> dict:
    """``["overrides.discrete_state_input=false"]`` -> ``{"overrides": {"discrete_state_input": False}}``: a
    spec's ``policy.options`` from the command line (YAML values, as overrides take them)."""
    from omegaconf import OmegaConf

    bad = [p for p in pairs if "=" not in p or not p.partition("=")[0].strip()]
    if bad:
        raise ValueError(f"backbone option {bad[0]!r} is not KEY=VALUE (for example -o norm_stats=assets/x)")
    return OmegaConf.to_container(OmegaConf.from_dotlist(pairs)) if pairs else {}


def _inspect_dataset(path: Path, as_json: bool) -> None:
    from .data.lerobot_format import LeRobotFormatError, describe, format_description, open_layout

    try:
        d = describe(open_layout(path))
    except LeRobotFormatError as e:
        _fail(e)
    if as_json:
        print(json.dumps(d, indent=2))
    else:
        console.print(format_description(d), markup=False, highlight=False)


def main():
    app()


if __name__ == "__main__":
    main()
