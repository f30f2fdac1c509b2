"""Sphinx configuration of the sb3-mi documentation (the layout and theme of Stable-Baselines3's)."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))
from sb3_mi.version import __version__

project = "sb3-mi"
author = "sb3-mi developers"
copyright = "2026, sb3-mi developers"
version = release = __version__

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.viewcode", "sphinx.ext.mathjax", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
master_doc = "index"
exclude_patterns = ["_build", "ENV_FNS.md"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
myst_heading_anchors = 3
suppress_warnings = ["myst.xref_missing", "myst.header"]
html_theme = "sphinx_rtd_theme"
html_title = f"sb3-mi {version}"
autodoc_inherit_docstrings = False  # gymnasium's and SB3's docstrings of inherited methods are not ours to format
