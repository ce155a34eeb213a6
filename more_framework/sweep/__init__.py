"""``more sweep``: a grid of ``more apply`` / ``more compare`` / ``more train`` runs, each cell a Ray task.

- :mod:`.schema`: the sweep file (YAML, pydantic), its cells and their ``grid``;
- :mod:`.plan`: a sweep file expanded into named cells, each with its equivalent serial command, and checked
  before any work (specs load, record names unique and free, output directories distinct);
- :mod:`.cell`: one cell run through exactly the code path of its serial command;
- :mod:`.ray_runner`: the cells as Ray tasks (a local Ray instance, or ``--address``), retries, records written
  as cells finish;
- :mod:`.table`: the merged table printed at the end.

docs/sweeps.md describes the format and the semantics.
"""
