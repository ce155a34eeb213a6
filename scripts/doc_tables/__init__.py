"""The generated blocks of the documents, one module per document (scripts/results_table.py writes them)."""
