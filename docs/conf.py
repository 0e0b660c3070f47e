"""Sphinx configuration of the sb3-sap documentation (``make docs`` builds it with warnings as errors)."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The docs document the checkout they live in, installed or not.
sys.path.insert(0, str(ROOT))

import sb3_sap  # noqa: E402

project = "sb3-sap"
author = "sb3-sap developers"
copyright = "2026, sb3-sap developers"
release = sb3_sap.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]

# MyST: $...$ math, ::: fences, and anchors for the headings of the pages (and of the included results files),
# so that a page can link to a section with [text](page.md#heading).
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

# The API pages: members in source order, the signature's type hints in the parameter list.
autodoc_member_order = "bysource"
autodoc_typehints = "description"

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-sap {release}"


def _drop_type_docstrings(app, what, name, obj, options, lines) -> None:
    """A module-level dict (``PAPER_HYPERPARAMS``) has no docstring of its own: autodoc would show ``dict``'s."""
    if what == "data" and lines and obj.__doc__ == type(obj).__doc__:
        lines.clear()


def setup(app) -> None:
    app.connect("autodoc-process-docstring", _drop_type_docstrings)
