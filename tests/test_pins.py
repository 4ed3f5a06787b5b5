"""The tested dependency set (tools/constraints.txt): the suite runs on exactly the pinned versions,
every package the set-up installs is pinned, and the ranges of pyproject.toml (what a library user
gets from `pip install modemap`) admit the pins."""
import re
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
PINS = ROOT / "tools" / "constraints.txt"
DEV = ROOT / "tools" / "requirements-dev.txt"


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _pins() -> dict:
    out = {}
    for line in PINS.read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep and version, f"tools/constraints.txt: '{line}' is not NAME==VERSION"
            out[_norm(name)] = version.strip()
    return out


def test_the_running_environment_is_the_pinned_set():
    pins = _pins()
    assert len(pins) > 30 and "numpy" in pins and "scipy" in pins and "pip" in pins
    installed = {_norm(d.metadata["Name"]): d.version for d in metadata.distributions()}
    wrong = {n: (v, installed[n]) for n, v in pins.items() if n in installed and installed[n] != v}
    assert not wrong, f"installed versions differ from tools/constraints.txt (pinned, installed): {wrong}"
    missing = sorted(set(pins) - set(installed) - {"atheris"})
    assert not missing, f"pinned but not installed (run tools/setup.sh): {missing}"
    # nothing the suite imports comes from outside the pins (modemap itself aside)
    unpinned = sorted(set(installed) - set(pins) - {"modemap", "setuptools", "wheel"})
    assert not unpinned, f"installed but not pinned (run tools/refresh_pins.sh): {unpinned}"


def test_every_direct_dependency_is_pinned_and_admitted_by_pyproject():
    pins = _pins()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    reqs = [Requirement(r) for r in project["project"]["dependencies"]]
    reqs += [Requirement(r) for r in project["build-system"]["requires"]]
    for extra in project["project"].get("optional-dependencies", {}).values():
        reqs += [Requirement(r) for r in extra]
    for r in reqs:
        name = _norm(r.name)
        assert name in pins, f"pyproject.toml needs {r.name}, which tools/constraints.txt does not pin"
        assert r.specifier.contains(pins[name], prereleases=True), \
            f"pyproject.toml asks {r} but the tested pin is {r.name}=={pins[name]}"
    dev = [Requirement(line) for line in DEV.read_text().splitlines()
           if line.strip() and not line.startswith("#")]
    assert {_norm(r.name) for r in dev} <= set(pins)
    # the ranges stay ranges: a library user must not be pinned to the tested set
    assert all(not str(r.specifier).startswith("==") for r in reqs)


def test_the_setup_installs_from_the_pins_and_carries_them_into_build_isolation():
    setup = (ROOT / "tools" / "setup.sh").read_text()
    assert 'export PIP_CONSTRAINT=$PINS' in setup
    installs = [ln for ln in setup.splitlines() if "pip install" in ln and "-e ." not in ln]
    assert installs and all('-c "$PINS"' in ln for ln in installs), installs
