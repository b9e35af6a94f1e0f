"""The layout holds to its rules (tests/import_graph.py measures them, from the source).

* no import circle between modules, at module level or inside functions;
* no import from a room to a higher one (tests/import_graph.LAYERS: the engine
  never imports the service; the store never imports the web app ...);
* no private name (``_name``) of one module used in another;
* a module over :data:`LONG` lines says why at its top: its docstring has a
  paragraph starting "Long module:".

:data:`KNOWN` lists what main holds against a rule today, each with whose room
it is in; the test fails on anything new, not on an entry that has gone.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests import import_graph

ROOT = Path(__file__).resolve().parent.parent
LONG = 500

#: exceptions on main, by rule: the measure's own wording -> why it stands
KNOWN: dict[str, dict[str, str]] = {
    "circles": {},
    "upward": {},
    "private": {},
    "long": {
        "engine.bench.accuracy": "speed's room",
        "service.bench.api": "speed's room",
        "engine.dem.scene": "speed's room",
        "engine.validation.crossval": "validate's room",
        "engine.laws.floclab_form": "lawform's room (over 500 lines on its branch)",
    },
}

STRUCTURE = import_graph.measure(ROOT)


def _new(rule: str, found: list[str]) -> list[str]:
    return sorted(set(found) - set(KNOWN[rule]))


def test_no_import_circle():
    circles = [" <-> ".join(c) for c in STRUCTURE.circles(lazy=True)]
    assert _new("circles", circles) == []


def test_no_import_back_up_a_layer():
    upward = [f"{i.source} -> {i.target}" for i in STRUCTURE.upward()]
    assert _new("upward", upward) == []


def test_no_private_name_used_outside_its_module():
    private = [f"{s} imports {t}" for s, t, _ in STRUCTURE.private_uses]
    assert _new("private", private) == []


def test_a_long_module_says_why_at_its_top():
    unexplained = []
    for module, lines in STRUCTURE.modules.items():
        if lines <= LONG:
            continue
        path = ROOT / (module.replace(".", "/") + ".py")
        if not path.exists():
            path = ROOT / module.replace(".", "/") / "__init__.py"
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        if not any(p.startswith("Long module:") for p in doc.split("\n\n")):
            unexplained.append(module)
    assert _new("long", unexplained) == [], f"over {LONG} lines without 'Long module:' at the top"


def test_the_measure_sees_what_it_should():
    """The rules above read a measure that finds the modules and their imports."""
    assert "engine.dem.runner" in STRUCTURE.modules and "service.web.app" in STRUCTURE.modules
    assert any(
        i.source == "service.web.app" and i.target.startswith("service.store")
        for i in STRUCTURE.imports
    )
