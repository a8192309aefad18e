"""The README and docs/*.md name only what exists.

Every dotted name ``tpsmc.x.y`` / ``plant_models.x`` they write is imported (the longest
module prefix) and its attributes looked up; every repository path they write
(``tpsmc/...``, ``tests/test_x.py::test_y``, ``docs/x.md``, ``studies/x.toml``, globs too)
must exist; every ``[text](link)`` to a file of the repository must resolve.
"""

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Folders and files at the top of the repository that a doc may name.
TOP = ("tpsmc", "plant_models", "fmu_src", "tests", "benchmarks", "docs", "studies")
TOP_FILES = ("README.md", "pyproject.toml", "build_fmu.py")

_DOTTED = re.compile(r"(?<![\w./-])((?:tpsmc|plant_models)(?:\.[A-Za-z_][A-Za-z0-9_]*)+)")
_PATH = re.compile(r"(?<![\w./-])((?:" + "|".join(TOP) + r")/[A-Za-z0-9_./*<>{}-]*"
                   r"(?:::[A-Za-z_][A-Za-z0-9_]*)?|(?:" + "|".join(
                       re.escape(f) for f in TOP_FILES) + r"))(?![\w/])")
_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def _texts():
    for doc in DOCS:
        yield doc, doc.read_text(encoding="utf-8")


def dotted_names():
    out = set()
    for doc, text in _texts():
        for m in _DOTTED.finditer(text):
            out.add((doc.relative_to(ROOT).as_posix(), m.group(1).rstrip(".")))
    return sorted(out)


def repository_paths():
    out = set()
    for doc, text in _texts():
        for m in _PATH.finditer(text):
            path = m.group(1).rstrip(".,:;)")
            if "<" in path or "{" in path:        # a pattern a user fills in
                continue
            out.add((doc.relative_to(ROOT).as_posix(), path))
    return sorted(out)


def links():
    out = set()
    for doc, text in _texts():
        for m in _LINK.finditer(text):
            target = m.group(1)
            if "://" in target or target.startswith("mailto:"):
                continue
            out.add((doc.relative_to(ROOT).as_posix(), target))
    return sorted(out)


def resolve(name: str):
    """The object a dotted name stands for: the longest importable module prefix, then
    attributes (a class's methods and attributes included)."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ModuleNotFoundError:
            continue
        for attr in parts[k:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(name)


def test_the_docs_name_things():
    assert len(dotted_names()) > 50 and len(repository_paths()) > 30


@pytest.mark.parametrize("doc,name", dotted_names())
def test_dotted_name_exists(doc, name):
    try:
        resolve(name)
    except (ImportError, AttributeError) as exc:
        pytest.fail(f"{doc} names {name}, which does not exist ({exc})")


@pytest.mark.parametrize("doc,path", repository_paths())
def test_repository_path_exists(doc, path):
    file, _, test = path.partition("::")
    matches = list(ROOT.glob(file)) if "*" in file else [ROOT / file]
    assert matches and all(p.exists() for p in matches), f"{doc} names {path}: not found"
    if test:
        names = {n.name for n in ast.walk(ast.parse(matches[0].read_text(encoding="utf-8")))
                 if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
        assert test in names, f"{doc} names {path}: no {test} in {file}"


@pytest.mark.parametrize("doc,target", links())
def test_link_resolves(doc, target):
    assert ((ROOT / doc).parent / target).exists(), f"{doc} links to {target}: not found"


def readme_snippets():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_python_snippets_run(tmp_path, monkeypatch):
    """Each ```python block of the README runs as written (in a scratch folder), and the
    names it prints are real objects."""
    snippets = readme_snippets()
    assert len(snippets) >= 2
    monkeypatch.chdir(tmp_path)
    for code in snippets:
        env = {}
        exec(compile(code, "README.md", "exec"), env)  # noqa: S102 - our own README
    assert (tmp_path / "fig34.csv").is_file()


def test_the_short_module_names_keep_working():
    """The names the README's snippets used before the layers were folders."""
    from tpsmc.cosim import CoSimulation, closed_loop  # noqa: F401
    from tpsmc.design.decay import max_decay_rate
    from tpsmc.design.pdc import design_pdc
    from tpsmc.design.tp import tp_transform
    from tpsmc.pdc import design_pdc as short_design_pdc
    from tpsmc.pdc import max_decay_rate as short_max_decay_rate
    from tpsmc.tp import tp_transform as short_tp_transform

    assert (short_tp_transform, short_design_pdc, short_max_decay_rate) == \
        (tp_transform, design_pdc, max_decay_rate)
