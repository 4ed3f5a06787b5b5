"""Statements of a default in the docs say what the code does. The one place a controller default
is set is ControllerSettings (cpp/include/modemap/controller.hpp), which the Python binding
modemap.core.Controller takes its keyword defaults from; the Python reference controller and
every sentence of README.md and docs/ that calls an order "the default" must agree with it."""
import re
from pathlib import Path

import modemap.core as core
from modemap import controller as reference

ROOT = Path(__file__).resolve().parents[1]
ORDERS = {"map": "map", "cost": "cost", "interval": "interval",
          "kMap": "map", "kCost": "cost", "kInterval": "interval"}
#: "X order (the default", "`X` (the default", "`kX` default", "X order, the default"
STATEMENT = re.compile(r"`?\b(kMap|kCost|kInterval|map|cost|interval)\b`?(?: order)?"
                       r"(?:\*\*)?(?:\s*\(|,\s*|\s*=\s*|\s+)(?:the\s+)?default\b([^)\n.;]*)")
#: words that make a statement history ("the default then", "from issue 10's second pass to ...")
HISTORY = re.compile(r"\b(then|until|was|from issue|since issue|again|before)\b")


def _default_order() -> str:
    m = re.search(r"candidate_order: \w+ = '(\w+)'", core.Controller.__init__.__doc__)
    assert m, "modemap.core.Controller's signature no longer shows candidate_order's default"
    return m.group(1)


def test_the_reference_controller_has_the_cpp_default_order():
    assert reference.DEFAULT_ORDER == _default_order()


def test_every_statement_of_the_default_order_names_it():
    want = _default_order()
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    found, wrong = 0, []
    for f in files:
        text = f.read_text()
        for m in STATEMENT.finditer(text):
            found += 1
            line = text.count("\n", 0, m.start()) + 1
            if ORDERS[m.group(1)] != want:
                wrong.append(f"{f.relative_to(ROOT)}:{line}: '{m.group(0).strip()}' (the default is {want})")
            elif HISTORY.search(m.group(2)):
                wrong.append(f"{f.relative_to(ROOT)}:{line}: '{m.group(0).strip()}' is history: "
                             f"say what the default is now (git keeps the rest)")
    assert not wrong, "\n".join(wrong)
    assert found >= 2      # the docs do state the default (README and cpp-core.md at least)


def test_the_statement_pattern_catches_the_forms_the_docs_use():
    for text, order in [("`interval` (the default: the mean", "interval"),
                        ("the cost order (the default)", "cost"),
                        ("`kCost` default", "cost"), ("cost order, the default", "cost"),
                        ("`interval` = the default now", "interval"),
                        ("**The interval order** (the default since", "interval")]:
        m = STATEMENT.search(text)
        assert m and ORDERS[m.group(1)] == order, text
    assert HISTORY.search(" from issue 10's second pass to its fourth")
    assert not STATEMENT.search("the default backend is DAQP")
