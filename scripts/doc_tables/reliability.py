"""docs/reliability.md: the fault-injection tests, counted from the test suites themselves."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent


FAULT_SUITES = ("tests/test_reliability_outputs.py", "tests/test_reliability_checks.py")


def fault_tables() -> str:
    """The fault-injection figures, from the ``FAULTS`` tables of the fault suites (each key must be a test of
    its module, so a renamed or deleted test cannot keep its count)."""
    import ast

    per_category: dict[str, list] = {}
    rows = []
    for rel in FAULT_SUITES:
        tree = ast.parse((ROOT / rel).read_text())
        tests = {n.name for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}
        faults = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                      and any(getattr(t, "id", None) == "FAULTS" for t in n.targets))
        for test, cats in faults.items():
            if test not in tests:
                raise SystemExit(f"{rel}: FAULTS names {test}, which is not a test of that module")
            for cat, n in cats.items():
                per_category.setdefault(cat, [0, 0])
                per_category[cat][0] += n
                per_category[cat][1] += 1
            rows.append(f"| `{rel}::{test}` | " + ", ".join(f"{c}: {n}" for c, n in cats.items()) + " |")
    total = sum(v[0] for v in per_category.values())
    head = ["| fault | injected | tests |", "|---|---|---|"]
    head += [f"| {c} | {v[0]} | {v[1]} |" for c, v in sorted(per_category.items())]
    head += [f"| **all** | **{total}** | **{len(rows)}** |", ""]
    return "\n".join(head + ["| test | faults |", "|---|---|"] + rows)
