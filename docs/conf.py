"""Sphinx configuration of the sb3-lapg documentation (MyST Markdown pages, autodoc API reference)."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

import sb3_lapg  # noqa: E402

project = "sb3-lapg"
author = "sb3-lapg contributors"
release = sb3_lapg.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "sphinx.ext.mathjax",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
master_doc = "index"
exclude_patterns = ["_build", "results/runs/**", "results/csv/**", "results/*.md", "results/**/*.md", "README.md"]
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_inherit_docstrings = False  # SB3's inherited docstrings use a different markup
napoleon_google_docstring = False
napoleon_numpy_docstring = False
nitpicky = False

html_theme = "alabaster"
html_title = f"sb3-lapg {release}"
html_static_path: list[str] = []
