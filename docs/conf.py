"""Sphinx configuration: the API from the docstrings (autodoc) and the Markdown pages of docs/ (myst-parser).

Build, warnings as errors: ``sphinx-build -W --keep-going -b html docs docs/_build/html``
"""

import sys
from pathlib import Path

# Document the checkout this file lives in, whatever sb3_adrqn is installed elsewhere.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sb3_adrqn.version import __version__  # noqa: E402

project = "sb3-adrqn"
author = "sb3-adrqn contributors"
copyright = "sb3-adrqn contributors"
version = release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
# figures/ holds the PNG and CSV files the Markdown pages link to: not documents.
exclude_patterns = ["_build", "figures", "Thumbs.db", ".DS_Store"]

# No intersphinx: the build needs no network. Cross-references to SB3, torch and gymnasium objects stay plain text
# (nitpicky is off, so they do not warn).
nitpicky = False

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"

# Markdown: "## Section" headings get anchors, so that links such as results.md#section resolve.
myst_heading_anchors = 3

html_theme = "sphinx_rtd_theme"  # from the docs extra
html_title = f"sb3-adrqn {release}"
