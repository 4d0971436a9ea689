"""Sphinx configuration of the fwmav-cosim manual (docs/).

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (what .ci/run does).
The pages are Markdown (myst-parser); the API reference comes from the docstrings (autodoc,
numpy style through napoleon). Nothing is fetched from the network.
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))           # the packages sit at the top of the clone

project = "fwmav-cosim"
author = "fwmav-cosim contributors"
try:
    from importlib.metadata import version as _version
    release = _version("fwmav-cosim")
except Exception:                       # not installed: the manual still builds
    release = "0.1.0"
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]

# Markdown: `#section` links to headings, up to level 3
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]

# the API reference
autodoc_default_options = {"undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"
napoleon_numpy_docstring = True
napoleon_google_docstring = False

html_theme = "alabaster"
html_title = "fwmav-cosim manual"
napoleon_use_ivar = True            # a dataclass's "Attributes" section, not a second entry
napoleon_use_param = False          # "name : description" is common here: no links from it

# The docstrings write absolute values and norms as |x| or |mu|max (plain-text maths); reST
# would read a bar as the start of a substitution reference. Escape every bar when autodoc
# reads a docstring, except inside ``literals`` and in grid tables, so the docstrings stay readable as text.
import re

_LITERAL = re.compile(r"(``.*?``)")
_BAR = re.compile(r"(?<!\\)\|")


def _escape_bars(app, what, name, obj, options, lines):
    for i, line in enumerate(lines):
        row = line.strip()
        if row.startswith(("+-", "+=")) or (row.startswith("| ") and row.endswith(" |")):
            continue                    # a grid table's border or row
        parts = _LITERAL.split(line)
        lines[i] = "".join(p if p.startswith("``") else _BAR.sub(r"\\|", p) for p in parts)


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars)
