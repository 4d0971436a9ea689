"""The manual's shape (issue 23, item 7): a short README that points to a Sphinx manual in
docs/ whose toctree lists every page. Cheap checks on the files; the real build (warnings as
errors) is a step of .ci/run."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = ROOT / "README.md"
README_MAX_LINES = 300


def toctree_entries(text):
    """The documents the ```{toctree} blocks of a MyST page list (options and blank lines
    skipped)."""
    entries = []
    for block in re.findall(r"^```\{toctree\}[^\n]*\n(.*?)^```", text, re.S | re.M):
        for line in block.splitlines():
            line = line.strip()
            if line and not line.startswith(":"):
                entries.append(line.removesuffix(".md"))
    return entries


def missing_from_toctree(index_text, pages):
    listed = set(toctree_entries(index_text))
    return sorted(p for p in pages if p not in listed | {"index"})


def test_readme_is_short():
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"


def test_readme_keeps_the_quick_start_commands_and_points_to_the_manual():
    text = README.read_text()
    quick = text[text.index("## Quick start"):]
    quick = quick[:quick.index("\n## ", 1)]
    assert re.search(r"^bash quickstart\.sh\b", quick, re.M)
    assert re.search(r"^bash \.ci/run\b", quick, re.M)
    assert (ROOT / "quickstart.sh").is_file()
    assert "the README's test command (`bash .ci/run`)" in (ROOT / ".ci" / "run").read_text()
    assert "docs/index.md" in text or "docs/getting-started.md" in text
    # one figure, and it exists
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(figures) == 1 and (ROOT / figures[0]).is_file(), figures


def test_readme_lists_every_subcommand():
    """The README's table of commands names every subcommand of `fwmav-cosim`."""
    from fwmav_cosim.cli import build_parser
    parser = build_parser()
    names = [name for action in parser._subparsers._group_actions for name in action.choices]
    text = README.read_text()
    table = text[text.index("## Commands"):]
    table = table[:table.index("\n## ", 1)]
    missing = [n for n in names if f"| `{n}" not in table]
    assert not missing, missing


def test_readme_is_not_a_development_log():
    text = README.read_text().lower()
    for phrase in ("this session", "last week", "we fixed", "before this change",
                   "after this change"):
        assert phrase not in text, phrase


def test_the_toctree_lists_every_page():
    pages = [p.stem for p in DOCS.glob("*.md")]
    assert "index" in pages and "model" in pages
    assert missing_from_toctree((DOCS / "index.md").read_text(), pages) == []


def test_the_toctree_check_has_teeth():
    index = "# x\n\n```{toctree}\n:maxdepth: 2\n\nmodel\ninterface.md\n```\n"
    assert toctree_entries(index) == ["model", "interface"]
    assert missing_from_toctree(index, ["index", "model", "interface", "ssp"]) == ["ssp"]


def test_sphinx_config_builds_offline_with_myst_and_autodoc():
    conf = (DOCS / "conf.py").read_text()
    for ext in ('"myst_parser"', '"sphinx.ext.autodoc"', '"sphinx.ext.napoleon"'):
        assert ext in conf, ext
    assert "intersphinx" not in conf              # .ci/run builds it without the network
    run = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"python -m sphinx -W --keep-going .*-b html docs docs/_build/html", run)
    assert '".[test,docs]"' in run
    assert "/docs/_build/" in (ROOT / ".gitignore").read_text().splitlines()


def test_the_api_pages_document_every_public_module():
    """Every module of the two packages (but private ones, the slave boot script and the
    generated slave scripts) has an automodule on an API page."""
    text = (DOCS / "api-fwmav-fmu.md").read_text() + (DOCS / "api-fwmav-cosim.md").read_text()
    documented = set(re.findall(r"^\.\. automodule:: (\S+)", text, re.M))
    skip = {"fwmav_fmu._jit", "fwmav_fmu.slaves.fwmav_boot", "fwmav_fmu.slaves.scripts",
            "fwmav_cosim.__main__"}
    modules = set()
    for package in ("fwmav_fmu", "fwmav_cosim"):
        for path in (ROOT / package).rglob("*.py"):
            rel = path.relative_to(ROOT).with_suffix("")
            if "native" in rel.parts or "data" in rel.parts:
                continue
            name = ".".join(rel.parts).removesuffix(".__init__")
            modules.add(name)
    missing = sorted(modules - documented - skip)
    assert not missing, missing
