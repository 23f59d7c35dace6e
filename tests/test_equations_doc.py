"""docs/EQUATIONS.md against the code, so the page cannot drift from it (as
tests/test_protocol_doc.py does for docs/PROTOCOL.md); and README.md's preset table
against the presets.  In process and fast: it parses, it runs nothing."""

from __future__ import annotations

import ast
import re
import typing
from functools import cache
from pathlib import Path

from telerecon.config import (
    Config,
    _field_types,
    describe_keys,
    list_presets,
    load_scenario,
    valid_keys,
)
from telerecon.local.registry import BASELINES, PAPER

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "EQUATIONS.md").read_text()
README = (ROOT / "README.md").read_text()
KEYS = {k.key: k for k in describe_keys()}
SECTIONS = tuple(f.name for f in Config.__dataclass_fields__.values())
#: a key's meaning that cites the paper: the key chooses between readings of it
CITES_PAPER = re.compile(r"\beq\. \d|\bRemark \d|\bas printed\b|\breading\b")


def table(text: str, name: str) -> list[list[str]]:
    """The body rows of the table between ``<!-- name -->`` and ``<!-- /name -->``."""
    m = re.search(rf"<!-- {name} -->\n(.*?)<!-- /{name} -->", text, re.S)
    assert m, f"no {name} table"
    rows = [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in m.group(1).strip().splitlines()]
    return rows[2:]  # past the head and the |---| line


def ticked(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def literal_values(key: str) -> tuple[str, ...] | None:
    """The choices of an enumerated key, in declaration order; None for any other key."""
    *path, leaf = key.split(".")
    cls = Config
    for p in path:
        cls = _field_types(cls)[p]
    typ = _field_types(cls)[leaf]
    return typing.get_args(typ) if typing.get_origin(typ) is typing.Literal else None


def test_the_switch_table_is_every_enumerated_key_with_its_values_and_default():
    rows = table(DOC, "switches")
    doc = {ticked(r[0])[0]: r for r in rows}
    assert len(doc) == len(rows), "a key listed twice"
    enumerated = {k for k in KEYS if literal_values(k) is not None}
    assert set(doc) == enumerated
    for key, r in doc.items():
        assert tuple(ticked(r[1])) == literal_values(key), key
        assert f'"{ticked(r[2])[0]}"' == KEYS[key].default, key
        assert r[3].split(":")[0] in ("yes", "no"), key


def test_every_key_whose_meaning_cites_the_paper_is_a_reading_in_the_doc():
    rows = {ticked(r[0])[0]: r for r in table(DOC, "switches")}
    citing = {k for k, info in KEYS.items()
              if literal_values(k) is not None and CITES_PAPER.search(info.meaning)}
    assert {"smdo.variant", "local.torque_input"} <= citing
    for key in citing:
        assert rows[key][3].startswith("yes"), key


def test_the_numeric_readings_are_keys_with_the_defaults_the_doc_gives():
    rows = table(DOC, "readings")
    assert {ticked(r[0])[0] for r in rows} >= {"sim.gravity", "reference.ramp_end",
                                                "local.hgp_theta"}
    for r in rows:
        key = ticked(r[0])[0]
        assert key in KEYS, key
        assert float(ticked(r[1])[0]) == float(KEYS[key].default), key


def test_every_key_the_doc_names_exists():
    named = {m.group(1) for m in re.finditer(r"`([a-z]+\.[A-Za-z_0-9.]+)(?:\s*=[^`]*)?`", DOC)
             if m.group(1).split(".")[0] in SECTIONS}
    assert len(named) > 20
    assert named - set(valid_keys()) == set()
    # a key = "value" the doc shows is one of that key's values
    for m in re.finditer(r'`([a-z]+\.[a-z_]+) = "([a-z_0-9]+)"`', DOC):
        choices = literal_values(m.group(1))
        assert choices is not None and m.group(2) in choices, m.group(0)


@cache
def defined(path: str) -> set[str]:
    """Every name ``path`` defines: module-level functions, classes and assignments, and
    ``Class.method`` for each method."""
    tree = ast.parse((ROOT / path).read_text())
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            out.add(node.name)
            if isinstance(node, ast.ClassDef):
                out |= {f"{node.name}.{b.name}" for b in node.body
                        if isinstance(b, ast.FunctionDef)}
        elif isinstance(node, ast.Assign):
            out |= {t.id for t in node.targets if isinstance(t, ast.Name)}
            out |= {e.id for t in node.targets if isinstance(t, ast.Tuple) for e in t.elts
                    if isinstance(e, ast.Name)}
    return out


def test_every_file_and_function_the_doc_names_is_in_the_code():
    refs = re.findall(r"`((?:remote|local|channel|robot|telerecon|assets)/[\w/]+\.(?:py|xml))"
                      r"(?::([\w.]+))?`", DOC)
    assert len(refs) > 30
    for path, name in refs:
        assert (ROOT / path).is_file(), path
        if name:
            assert name in defined(path), f"{path}:{name}"
    # the plain-text references in the equation blocks, "file.py:name" after the equation
    for path, name in re.findall(r"\s((?:remote|local)/\w+\.py):([\w.]+)\n", DOC):
        assert name in defined(path), f"{path}:{name}"
    # and the names the doc ties to a code constant
    assert "`BLOWUP`" in DOC and "BLOWUP" in defined("local/observers.py")


# ---------------------------------------------------------------------- README


def test_the_readme_preset_table_is_every_preset_with_the_methods_it_runs():
    rows = table(README, "presets")
    doc = {ticked(r[0])[0]: r for r in rows}
    assert list(doc) == [name for name, _ in list_presets()]
    for name, r in doc.items():
        assert methods_of(r[2]) == load_scenario(name).config.local.methods, name


def methods_of(cell: str) -> list[str]:
    """A preset's methods as the README's table writes them: names in backticks, and the
    words "the paper's three" and "the three baselines" for those groups, in order."""
    out: list[str] = []
    for m in re.finditer(r"`([^`]+)`|the paper's three|the three baselines", cell):
        out += ([m.group(1)] if m.group(1) else
                list(PAPER if m.group(0).startswith("the paper") else BASELINES))
    return out


def test_the_readme_links_every_doc_and_each_link_resolves():
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README)
    for link in links:
        if not link.startswith("http"):
            assert (ROOT / link).exists(), link
    for doc in ("REPRODUCTION", "BEYOND", "LIVE", "API", "PROTOCOL", "PERFORMANCE", "GUIDE",
                "MODELLING", "EQUATIONS"):
        assert f"docs/{doc}.md" in links, doc
