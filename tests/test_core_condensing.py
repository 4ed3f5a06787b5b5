"""C++ condensing (modemap.core.condense) equals python/modemap/condensing.py to 1e-9."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import core_maps  # noqa: E402

core = pytest.importorskip("modemap.core")
from modemap.condensing import condense  # noqa: E402
from modemap.map_file import read_map  # noqa: E402


@pytest.mark.parametrize("map_path", core_maps.pendulum_maps(), ids=lambda p: p.name)
def test_condensing_matches_python(map_path):
    py = read_map(map_path)
    cpp = core.load_map(str(map_path))
    rng = np.random.default_rng(3)
    seqs = sorted({s.z for s in py.sequences})
    seqs += [tuple(int(v) for v in rng.integers(0, 2, py.problem.N)) for _ in range(10)]
    for z in seqs:
        a = condense(py.problem, z)
        b = core.condense(cpp, list(z))
        assert b["z"] == tuple(z)
        for key in ("H", "F", "f", "Y", "y", "G", "w", "E"):
            ref = np.asarray(getattr(a, key))
            got = np.asarray(b[key]).reshape(ref.shape)
            scale = max(1.0, float(np.max(np.abs(ref))))
            assert np.max(np.abs(got - ref)) <= 1e-9 * scale, (z, key)
        assert abs(b["y0"] - a.y0) <= 1e-9 * max(1.0, abs(a.y0))


def test_condensing_matches_python_on_the_humanoid(tmp_path):
    """n = m = 8, five modes: the block indexing of a multi-input system."""
    from modemap.map_file import ModeSequenceMap, write_map
    from modemap.systems import humanoid

    prob = humanoid.problem()
    path = tmp_path / "humanoid_nosequences.modemap"
    write_map(ModeSequenceMap(prob, [], {"system": "humanoid"}), path)
    cpp = core.load_map(str(path))
    assert (cpp.n, cpp.m, cpp.n_modes) == (8, 8, 5)
    rng = np.random.default_rng(5)
    for _ in range(5):
        z = tuple(int(v) for v in rng.integers(0, prob.system.n_modes, prob.N))
        a = condense(prob, z)
        b = core.condense(cpp, list(z))
        for key in ("H", "F", "f", "Y", "y", "G", "w", "E"):
            ref = np.asarray(getattr(a, key))
            got = np.asarray(b[key]).reshape(ref.shape)
            assert np.max(np.abs(got - ref)) <= 1e-9 * max(1.0, float(np.max(np.abs(ref)))), (z, key)
