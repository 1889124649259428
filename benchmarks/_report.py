"""Shared by the benchmark scripts: write a generated section into a markdown file, replacing an older one."""

import re
from pathlib import Path


def write_section(doc: Path, section_id: str, section: str, title: str) -> None:
    """Replace the block between ``<!-- section_id -->`` and ``<!-- /section_id -->`` in ``doc`` (or append it)."""
    text = doc.read_text() if doc.exists() else f"# {title}\n\n"
    pattern = re.compile(f"<!-- {re.escape(section_id)} -->.*?<!-- /{re.escape(section_id)} -->\n", re.S)
    text = pattern.sub(lambda _: section, text) if pattern.search(text) else text + "\n" + section
    doc.write_text(text)
