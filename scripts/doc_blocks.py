"""Rewrite a generated block (between two HTML-comment markers) of a markdown document."""

from __future__ import annotations

import re
from pathlib import Path


def replace_block(doc: Path, begin: str, end: str, block: str, heading: str = "") -> None:
    """Replace ``begin ... end`` in ``doc`` by ``block`` (which includes the markers); append it, after
    ``heading``, when the document has no such block yet."""
    text = doc.read_text()
    if begin in text:
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: block, text, flags=re.S)
    else:
        text += "\n" + heading + block + "\n"
    doc.write_text(text)
    print(f"updated {doc}")
