"""Write every generated table (docs/results.md, docs/zoo.md, README.md, benchmarks/results/*.md) from the
committed run records in results/records/ and the zoo's recorded evaluations.

Each row names the command that writes its record (``--record NAME``; scripts/results_*.sh run them all); then
`python scripts/results_table.py` rewrites the generated blocks, and `--check` only says whether they are current
(the suite runs it). A row whose record is missing reads "not run"; one whose code has changed since its run is
marked with the files that changed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pi05_memory
from doc_blocks import replace_in_text
from doc_tables import evaluation, gait, inline, method, patience, readme_zoo, reliability, results_rows

ROOT = Path(__file__).resolve().parent.parent


def documents() -> dict[Path, list[tuple[str, str, str]]]:
    """Every generated block: document -> [(marker, heading written before a new block, content)]."""
    results = [(marker, heading, "\n\n".join(f"### {title}\n\n{body}" for title, body in tables))
               for marker, heading, tables in results_rows.blocks()]
    results.append(("labeler", "## Learned labeler: agreement with the geometry rule\n\n",
                    results_rows.labeler_block()))
    return {ROOT / "docs" / "results.md": results,
            ROOT / "README.md": [("readme", "", readme_zoo.readme_block())],
            ROOT / "docs" / "zoo.md": [("entries", "", readme_zoo.entries_block()),
                                       ("zoo", "## Evaluations of the shipped entries\n\n", readme_zoo.zoo_block())],
            ROOT / "docs" / "reliability.md": [("faults", "", reliability.fault_tables())],
            ROOT / "docs" / "method.md": [("diagnostics", "", method.diagnostics_block()),
                                          ("tune", "", method.tune_block()),
                                          ("proxy", "", method.proxy_block()),
                                          ("edit_path", "", method.diagnostic_script_block("edit_path")),
                                          ("wide_failures", "", method.diagnostic_script_block("push_t_wide_failures")),
                                          ("anchor_rollouts", "", method.anchor_rollouts_block()),
                                          ("wide200", "", method.wide200_block()),
                                          ("interp_loss", "", method.interpolation_loss_block()),
                                          ("criterion", "", method.criterion_block()),
                                          ("patience", "", patience.patience_block())],
            ROOT / "docs" / "pi05.md": [("pi05_memory", "", pi05_memory.memory_block())],
            ROOT / "docs" / "evaluation.md": [("offline", "", evaluation.offline_block())],
            ROOT / "docs" / "tasks" / "quadruped.md": [("gait", "## The shipped gait\n\n", gait.gait_block())]}


def rendered() -> dict[Path, str]:
    """The new text of every generated document (the results documents and the benchmark pages)."""
    import bench_render

    out = {}
    for doc, items in documents().items():
        text = doc.read_text()
        for marker, heading, content in items:
            begin, end = f"<!-- generated:{marker}:begin -->", f"<!-- generated:{marker}:end -->"
            text = replace_in_text(text, begin, end, f"{begin}\n\n{content}\n\n{end}", heading)
        out[doc] = text
    # numbers quoted in prose (doc_tables.inline), in any document
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        text = out.get(doc, doc.read_text())
        if inline.MARK.search(text):
            out[doc] = inline.fill(text)
    out.update(bench_render.rendered())
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="rewrite the generated tables from the committed run records")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a document differs")
    a = ap.parse_args(argv)
    stale = []
    for path, text in rendered().items():
        old = path.read_text() if path.exists() else None
        if old == text:
            continue
        stale.append(path)
        if not a.check:
            path.write_text(text)
            print(f"updated {path.relative_to(ROOT)}")
    if a.check and stale:
        print("out of date with the records: " + ", ".join(str(p.relative_to(ROOT)) for p in stale)
              + "; run python scripts/results_table.py")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
