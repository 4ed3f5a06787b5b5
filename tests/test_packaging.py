"""modemap as an installed package (issue 12): declared dependencies, package data found through
the package, outputs outside it, the wheel's build outside the source tree, the pinned C sources.

The full route -- a copy of the checkout, `pip wheel`, a fresh venv, `pip install` of the wheel,
`modemap demo pendulum` in an empty directory -- is tools/check_wheel.sh (about 4-5 minutes on
two loaded cores: a whole C++ build); it runs here only with MODEMAP_TEST_WHEEL=1."""
import ast
import os
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())

#: distribution name -> top-level module it provides (where they differ)
MODULE_OF = {"PySCIPOpt": "pyscipopt", "pillow": "PIL"}


def _requirement_name(req: str) -> str:
    for sep in "<>=!~[; ":
        req = req.split(sep)[0]
    return req


def _imported_modules():
    """Top-level modules imported anywhere in python/modemap (absolute imports only)."""
    mods = set()
    for path in (ROOT / "python" / "modemap").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                mods.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods.add(node.module.split(".")[0])
    return mods


def test_every_third_party_import_is_declared():
    deps = {_requirement_name(r) for r in PYPROJECT["project"]["dependencies"]}
    extras = {_requirement_name(r) for rs in PYPROJECT["project"]["optional-dependencies"].values()
              for r in rs}
    declared = {MODULE_OF.get(d, d) for d in deps | extras}
    third_party = {m for m in _imported_modules()
                   if m not in sys.stdlib_module_names and m not in ("modemap", "gurobipy")}
    # gurobipy: --solver gurobi only, through cvxpy, documented as the user's own licence.
    assert third_party - declared == set()
    for direct in ("clarabel", "highspy", "lcm"):
        assert direct in _imported_modules() and direct in deps


def test_scip_is_an_extra_and_lcm_a_dependency():
    deps = {_requirement_name(r) for r in PYPROJECT["project"]["dependencies"]}
    assert "PySCIPOpt" not in deps and "lcm" in deps
    assert [_requirement_name(r) for r in PYPROJECT["project"]["optional-dependencies"]["scip"]] == ["PySCIPOpt"]


def test_a_wheel_builds_outside_the_source_tree():
    skb = PYPROJECT["tool"]["scikit-build"]
    assert skb["build-dir"] == ""          # scikit-build-core's temporary directory
    editable = [o for o in skb.get("overrides", []) if o.get("if", {}).get("state") == "editable"]
    assert editable and editable[0]["build-dir"].startswith("build/")


def test_lcm_missing_is_a_clear_error(tmp_path):
    code = ("import sys; sys.modules['lcm'] = None\n"
            "from modemap.cli import main\n"
            f"sys.exit(main(['plot', 'log', {str(tmp_path / 'x.lcmlog')!r}, '-o', {str(tmp_path / 'x.png')!r}]))")
    (tmp_path / "x.lcmlog").write_bytes(b"")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "pip install lcm" in r.stderr and "Traceback" not in r.stderr


def test_package_data_of_an_installed_layout(monkeypatch, tmp_path):
    """As in a wheel: no checkout; the message definitions, their generated bindings and the map
    come from modemap/ in site-packages (the editable install has them there too)."""
    from modemap import lcm_loop, resources
    from modemap.lcm_loop import bindings

    site = Path(sysconfig.get_paths()["purelib"]) / "modemap"
    if not (site / "lcm_types" / "python" / "modemap_lcm" / "state_t.py").is_file():
        pytest.skip(f"no installed package data in {site} (run tools/setup.sh)")
    monkeypatch.setattr(resources, "_checkout", lambda: None)
    monkeypatch.setattr(bindings, "_types", None)
    monkeypatch.setenv("MODEMAP_CACHE_DIR", str(tmp_path / "cache"))
    assert resources.data_path("lcm_types") == site / "lcm_types"
    assert resources.data_path("maps", "pendulum.modemap") == site / "maps" / "pendulum.modemap"
    t = lcm_loop.lcm_types()
    assert t.directory == site / "lcm_types" / "python" / "modemap_lcm"
    from test_lcm_messages import FINGERPRINTS

    assert t.state_t._get_packed_fingerprint().hex() == FINGERPRINTS["state_t"]
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").rglob("*.py"))
    # Byte for byte what the checkout holds.
    for name in ("state_t.lcm", "command_t.lcm"):
        assert (site / "lcm_types" / name).read_bytes() == (ROOT / "lcm_types" / name).read_bytes()


def test_checkout_bindings_are_generated_into_the_user_cache(monkeypatch, tmp_path):
    from modemap import lcm_loop, resources
    from modemap.lcm_loop import bindings

    try:
        lcm_loop._lcm_gen()
    except lcm_loop.LcmUnavailable as e:
        pytest.skip(str(e))
    monkeypatch.setattr(bindings, "_types", None)
    monkeypatch.delenv("MODEMAP_LCM_PY_DIR", raising=False)
    monkeypatch.setenv("MODEMAP_CACHE_DIR", str(tmp_path / "cache"))
    assert resources.data_path("lcm_types") == ROOT / "lcm_types"
    t = lcm_loop.lcm_types()
    generated = sorted(p.name for p in (tmp_path / "cache" / "lcm_python").rglob("*_t.py"))
    assert generated == sorted(f"{n}.py" for n in lcm_loop.TYPE_NAMES)
    assert t.command_t._get_packed_fingerprint().hex() == "cd9dbc86d4a883e5"


def test_demo_writes_under_the_current_directory():
    from modemap.cli import build_parser

    args = build_parser().parse_args(["demo", "pendulum"])
    assert not Path(args.out_dir).is_absolute() and Path(args.out_dir) == Path("build/demo")


def _cmake_fetch(tmp_path, sha, download_dir):
    script = tmp_path / "fetch.cmake"
    script.write_text(f'include("{ROOT}/cmake/modemap_deps.cmake")\n'
                      f'_modemap_fetch_sdist(out daqp 0.11.0 {sha} "{download_dir}")\n'
                      'message(STATUS "got ${out}")\n')
    return subprocess.run(["cmake", "-P", str(script)], capture_output=True, text=True, timeout=120)


def test_pinned_sdist_is_hash_checked(tmp_path):
    """An sdist of the right name but the wrong content is never used: the fetch goes to the
    index, which has no file with that hash, and stops with the reason."""
    dl = tmp_path / "dl"
    dl.mkdir()
    (dl / "daqp-0.11.0.tar.gz").write_bytes(b"not the daqp sources")
    bogus = "0" * 64
    r = _cmake_fetch(tmp_path, bogus, dl)
    err = " ".join(r.stderr.split())  # CMake wraps its messages
    assert r.returncode != 0
    assert ("lists no daqp-0.11.0.tar.gz with sha256 " + bogus in err
            or "cannot read the PyPI index" in err), r.stderr[-2000:]
    # The right hash accepts a verified copy without any download.
    cached = ROOT / ".cache" / "deps" / "daqp-0.11.0.tar.gz"
    if cached.is_file():
        good = "2f27baf18d2acca14186498e651b34e0bed455627e777d3fd8ba655e7e40f920"
        r = _cmake_fetch(tmp_path, good, cached.parent)
        assert r.returncode == 0 and f"got {cached}" in r.stdout, r.stderr


@pytest.mark.skipif(os.environ.get("MODEMAP_TEST_WHEEL") != "1",
                    reason="slow (a full wheel build, ~4-5 min): set MODEMAP_TEST_WHEEL=1 or run tools/check_wheel.sh")
def test_wheel_installs_and_runs_the_demo_in_a_fresh_venv(tmp_path):
    r = subprocess.run(["bash", str(ROOT / "tools" / "check_wheel.sh"), str(tmp_path / "w")],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-4000:]
    assert "OK:" in r.stderr and "demo: success True" in r.stderr
