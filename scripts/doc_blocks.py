"""Rewrite a generated block (between two HTML-comment markers) of a markdown document."""

from __future__ import annotations

import re
from pathlib import Path


def replace_in_text(text: str, begin: str, end: str, block: str, heading: str = "") -> str:
    """``text`` with ``begin ... end`` replaced by ``block`` (which includes the markers); the block is appended,
    after ``heading``, when the text has no such block yet."""
    if begin in text:
        return re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: block, text, flags=re.S)
    return text + "\n" + heading + block + "\n"


def replace_block(doc: Path, begin: str, end: str, block: str, heading: str = "") -> None:
    """Replace ``begin ... end`` in ``doc`` by ``block``; append it, after ``heading``, when the document has no
    such block yet."""
    text = doc.read_text()
    new = replace_in_text(text, begin, end, block, heading)
    if new != text:
        doc.write_text(new)
        print(f"updated {doc}")
