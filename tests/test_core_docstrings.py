"""modemap.core documents itself: every public function, class, method and property has a
docstring that says more than its signature (arguments, units, what comes back),
Controller.statistics() documents every key it returns, and a Map prints its shape."""
import inspect
import re

import pytest

import modemap.core as core
from modemap.resources import data_path


def _public():
    """(qualified name, object) of every public function, class, method and property."""
    for name, obj in sorted(vars(core).items()):
        if name.startswith("_"):
            continue
        yield name, obj
        if inspect.isclass(obj) and not issubclass(obj, BaseException):
            for attr, member in sorted(vars(obj).items()):
                if attr.startswith("_") and attr != "__init__":
                    continue
                yield f"{name}.{attr}", member


def _own_text(doc: str, short: str) -> str:
    """The docstring without pybind11's signature line ("short(self: ..., x: ...) -> type"),
    which it puts first, then a blank line before the text given in the binding (if any)."""
    lines = doc.strip().splitlines()
    if lines and lines[0].startswith(f"{short}(") and (len(lines) == 1 or not lines[1].strip()):
        lines = lines[1:]
    return "\n".join(lines).strip()


def test_there_is_something_to_check():
    names = dict(_public())
    for n in ("Map", "Map.region", "Map.n", "Controller.step", "Controller.statistics", "load_map",
              "PwaModel.step", "CondensedMiqpModel.solve", "MapFileError", "hull_nearest"):
        assert n in names


@pytest.mark.parametrize("name,obj", list(_public()), ids=[n for n, _ in _public()])
def test_every_public_callable_has_a_docstring_longer_than_its_signature(name, obj):
    doc = obj.__doc__ or ""
    if isinstance(obj, property):
        assert len(doc.strip()) >= 15, f"{name}: property without a docstring"
        return
    own = _own_text(doc, name.split(".")[-1])
    signature = doc.strip().splitlines()[0] if doc.strip() else ""
    assert own and len(own) > 30, f"{name}: no docstring beyond the signature: {doc!r}"
    if callable(obj) and not inspect.isclass(obj) and signature.startswith(name.split(".")[-1]):
        # the arguments the signature names appear in the text
        args = re.findall(r"(\w+): ", signature.split("(", 1)[1])
        missing = [a for a in args if a != "self" and a not in own]
        assert not missing, f"{name}: arguments {missing} not explained in {own!r}"


def test_statistics_documents_every_key():
    m = core.load_map(str(data_path("maps", "pendulum.modemap")))
    ctl = core.Controller(m)
    ctl.step([0.1, 0.0])
    doc = core.Controller.statistics.__doc__
    documented = set(re.findall(r"^(\w+)\s{2,}\S", doc, flags=re.M))
    assert set(ctl.statistics()) == documented
    for key in ("latency_p50", "latency_p99", "latency_max"):
        assert re.search(rf"^{key} .*seconds", doc, flags=re.M), key


def test_step_documents_every_key():
    m = core.load_map(str(data_path("maps", "pendulum.modemap")))
    r = core.Controller(m).step([0.1, 0.0])
    doc = core.Controller.step.__doc__
    for key in r:
        if key == "utime":
            continue
        assert re.search(rf"\b{key}\b", doc), key


def test_map_repr_names_its_shape():
    m = core.load_map(str(data_path("maps", "pendulum.modemap")))
    text = repr(m)
    assert text == (f"<modemap.core.Map n={m.n} m={m.m} horizon={m.horizon} modes={m.n_modes} "
                    f"sequences={m.n_sequences} (0 in vertex form) period=0.01 s>")
