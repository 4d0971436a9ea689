"""Every file reference in the code, the CLI help and the docs points inside the project.

A clone has no spec folder next to it: a reference to a file outside the repository, or to
a project path that does not exist, fails here with the file, line and reference named.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SKIP_DIRS = {".git", ".venv", "fmus", "results", "build", "__pycache__", ".pytest_cache",
             ".hypothesis", "_build"}          # _build: the manual built by Sphinx (docs/_build)
GENERATED = {"fmus", "results", "build", "_build"}  # written by build.py, runs, Sphinx; untracked
TEXT_SUFFIXES = {".py", ".md", ".toml", ".sh", ".csv", ".txt", ".cfg"}
PROJECT_DIRS = ("docs", "fwmav_cosim", "fwmav_fmu", "tests", "bench", "examples", ".ci")
# the spec files of the project's authors, which a clone does not have (spelled in parts
# so that this file does not match itself)
FORBIDDEN = [re.compile(p) for p in (r"\.\./" + "shared", "/work/" + "shared",
                                     r"\b" + "INTER" + r"FACE\.md", r"\b" + "MO" + r"DEL\.md",
                                     r"\b" + "STY" + r"LE\.md")]
_EXT = r"(?:md|py|toml|csv|json|sh|txt|fmu|png|ssp)"
_DIRS = "|".join(map(re.escape, PROJECT_DIRS))
PATH_RE = re.compile(r"(?<![\w./<>{}-])((?:\.\./)+[\w.-]+(?:/[\w.-]+)*|(?:%s)/(?:[\w.-]+/)*"
                     r"(?:[\w-][\w.-]*\.%s\b|[\w.-]+/))" % (_DIRS, _EXT))
LINK_RE = re.compile(r"\]\(([^)\s]+)\)")
# scenario snippets in docs and tests quote paths relative to the shipped scenarios' folder
SCENARIO_BASE = ROOT / "fwmav_cosim" / "scenarios"


def project_files():
    for path in sorted(ROOT.rglob("*")):
        rel = path.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts[:-1]):
            continue
        if path == Path(__file__).resolve():
            continue                    # this checker, with its deliberate bad examples
        if path.is_file() and (path.suffix in TEXT_SUFFIXES or rel.as_posix() == ".ci/run"):
            yield path


def _inside(path):
    try:
        return path.resolve().relative_to(ROOT)
    except ValueError:
        return None


def _bases(source):
    return (source.parent, ROOT, SCENARIO_BASE)


def _exists(ref, source):
    """A reference resolves relative to its file, the project root or (for scenario
    snippets) the shipped scenarios' folder; generated folders need not exist."""
    ref = ref.split("#")[0]
    for base in _bases(source):
        target = base / ref
        rel = _inside(target)
        if rel is None:
            continue
        if any(part in GENERATED for part in rel.parts):
            return True
        if target.exists():
            return True
    return False


def line_problems(line, source, where):
    found = []
    for pattern in FORBIDDEN:
        if pattern.search(line):
            found.append(f"{where}: refers to a file outside the project "
                         f"({pattern.pattern!r}): {line.strip()}")
    refs = [m.group(1) for m in PATH_RE.finditer(line)]
    if source.suffix == ".md":
        refs += [t for t in LINK_RE.findall(line) if not re.match(r"^(https?:|mailto:|#)", t)]
    for ref in refs:
        if ref.startswith("../") and all(_inside(b / ref) is None for b in _bases(source)):
            found.append(f"{where}: '{ref}' points outside the project")
        elif not _exists(ref, source):
            found.append(f"{where}: '{ref}' does not exist in the project")
    return found


def problems():
    found = []
    for path in project_files():
        rel = path.relative_to(ROOT)
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            found += line_problems(line, path, f"{rel}:{number}")
    return found


def test_every_reference_points_inside_the_project():
    assert problems() == []


def test_the_check_has_teeth():
    """The check fires on the references it is meant to catch, and only on those."""
    probe = ROOT / "docs" / "probe.md"          # a virtual file in docs/
    text = "\n".join(
        line_problems("see ../../../shared/spec/INTER" "FACE.md and [the model](nowhere.md),",
                      probe, "1")
        + line_problems("`docs/no_such_file.md`, `examples/my_controller/`, docs/model.md, "
                        "[model](model.md), `fmus/design/gain_schedule.json`", probe, "2"))
    assert "'../../../shared/spec/INTER" "FACE.md' points outside the project" in text
    assert "1: refers to a file outside the project" in text
    assert "'nowhere.md' does not exist" in text
    assert "'docs/no_such_file.md' does not exist" in text
    assert "my_controller" not in text and "model.md'" not in text and "fmus" not in text


def test_cli_help_names_only_project_files():
    from fwmav_cosim.cli import build_parser
    parser = build_parser()
    texts = [parser.format_help()]
    for action in parser._subparsers._group_actions:
        texts += [sub.format_help() for sub in action.choices.values()]
    text = "\n".join(texts)
    for pattern in FORBIDDEN:
        assert not pattern.search(text), pattern.pattern
    for ref in set(PATH_RE.findall(text.replace("\n", " "))):
        assert _exists(ref, ROOT / "README.md"), ref
    assert "docs/interface.md" in text
