"""What a build promises across machines (modemap.map_equality): the same sequences and the same
sets up to rounding, checked against maps committed from the pinned set; and what it promises on
one machine: the same bytes (tests/test_build_robust.py compares orders of work)."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from modemap.coverage import build_map
from modemap.map_equality import map_differences
from modemap.map_file import StoredSequence, read_map, to_bytes
from modemap.polytope import Polytope
from modemap.systems import pendulum

DATA = Path(__file__).resolve().parent / "data"
#: tests/data/pendulum_reference_{form}.modemap: `modemap build pendulum --samples 1500 --seed 0
#: --reproducible --region-form {form}` on the pinned set (tools/constraints.txt)
REFERENCE = {form: DATA / f"pendulum_reference_{form}.modemap" for form in ("halfspaces", "vertices")}


@pytest.fixture(scope="module")
def prob():
    return pendulum.problem()


@pytest.mark.parametrize("form", ["halfspaces", "vertices"])
def test_a_fresh_build_is_the_committed_reference_up_to_rounding(prob, form):
    built = build_map(prob, 1500, seed=0, reproducible=True, form=form).to_map()
    ref = read_map(REFERENCE[form])
    assert len(ref.sequences) > 5
    assert map_differences(built, ref) == []
    # on the machine that committed it the bytes are equal too; elsewhere only the sets are
    print(f"{form}: byte-identical to the reference: {to_bytes(built) == REFERENCE[form].read_bytes()}")


def _replace(mmap, k, **changes):
    seqs = list(mmap.sequences)
    seqs[k] = dataclasses.replace(seqs[k], **changes)
    return dataclasses.replace(mmap, sequences=seqs)


def test_differences_beyond_rounding_are_named():
    ref = read_map(REFERENCE["halfspaces"])
    assert map_differences(ref, ref) == []
    s = ref.sequences[3]
    # rounding-sized noise (what another CPU's BLAS gives) is equal; 1e-6 is not
    noisy = _replace(ref, 3, vertices=s.vertices * (1 + 1e-13),
                     region=Polytope(s.region.A * (1 + 1e-13), s.region.b))
    assert map_differences(ref, noisy) == []
    moved = _replace(ref, 3, vertices=s.vertices + 1e-6)
    diff = map_differences(ref, moved)
    assert len(diff) == 1 and diff[0].startswith("entry 3 ") and "vertices differ by 1e-06" in diff[0]
    tilted = _replace(ref, 3, region=Polytope(s.region.A, s.region.b + 1e-5))
    assert "facets differ by 1e-05" in map_differences(ref, tilted)[0]
    # the facet rows compare as sets: another row order is the same region
    perm = np.arange(s.region.A.shape[0])[::-1]
    assert map_differences(ref, _replace(ref, 3, region=Polytope(s.region.A[perm], s.region.b[perm]))) == []
    other = _replace(ref, 3, z=tuple(1 - np.asarray(s.z)))
    assert "mode sequence" in map_differences(ref, other)[0]
    vform = _replace(ref, 3, region=None)
    assert "stored by halfspaces against vertices" in map_differences(ref, vform)[0]
    fewer = dataclasses.replace(ref, sequences=ref.sequences[:-1])
    assert map_differences(ref, fewer) == [f"{len(ref.sequences)} stored sequences against "
                                           f"{len(ref.sequences) - 1}"]
    many = dataclasses.replace(ref, sequences=[StoredSequence(t.z, t.region, t.vertices + 1.0)
                                               for t in ref.sequences])
    d = map_differences(ref, many, limit=3)
    assert len(d) == 4 and d[-1].startswith("... and ")
