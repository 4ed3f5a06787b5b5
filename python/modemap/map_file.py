"""Writer and reader of the binary map file; the format is specified in docs/map-format.md."""
from __future__ import annotations

import io
import json
import os
import re
import stat
import struct
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from .polytope import Polytope, PolytopeStack
from .problem import MpcProblem, ParameterSpace
from .pwa import MAX_COORDINATE_NAME, Mode, PwaSystem

MAGIC = b"MODEMAP\x00"
# Map format versions (docs/versioning.md): one integer, raised on any change a previous reader
# would misread. This reader reads every version from 1 to FORMAT_VERSION and refuses a newer
# one naming it; the writer writes the lowest version that can represent the map.
VERSION = 1                     # every region stored by halfspaces (and vertices)
VERSION_VERTEX_FORM = 2         # a region may be stored by its vertices alone (0 rows)
FORMAT_VERSION = VERSION_VERTEX_FORM    # the newest version this modemap reads and writes
VERSIONS = tuple(range(1, FORMAT_VERSION + 1))
HEADER = struct.Struct("<8sIIQIIIIII")  # 48 bytes
VERTEX_TOL = 1e-6
# The bounds of docs/map-format.md, "Validation"; cpp/src/map_file.cpp has the same.
MAX_MAGNITUDE = 1e12            # |v| of every stored number
MAX_FILE_SIZE = 1 << 30
MAX_JSON_DEPTH = 64
MAX_JSON_NUMBER_LENGTH = 64
MIN_SAMPLING_PERIOD, MAX_SAMPLING_PERIOD = 1e-6, 10.0
#: metadata "state_names" / "input_names": n / m strings of 1 to MAX_COORDINATE_NAME characters
#: (Unicode code points), e.g. "q [rad]": the plots' axis labels (pwa.PwaSystem checks the same)
SYMMETRY_TOL = 1e-9             # relative to max(1, max |M|)
PSD_TOL = 1e-9                  # lambda_min >= -PSD_TOL max(1, lambda_max)
PD_MIN_RATIO = 1e-12            # R: lambda_min > PD_MIN_RATIO lambda_max > 0
VERTEX_WORK_PER_BYTE = 256      # rows x vertices x n <= this x region bytes
_VERTEX_CHUNK = 1 << 20         # entries of the vertices x rows product held at once


class MapFileError(ValueError):
    """A map file that does not follow docs/map-format.md; the message names the byte offset."""


@dataclass
class StoredSequence:
    """One entry of the map: mode sequence z (0-based) with its inner approximation of X_f^z.

    ``region`` is the halfspace form {x | A x <= b}; None means the vertex form: the region is
    conv(vertices) (format version 2, docs/map-format.md).
    """

    z: tuple
    region: Optional[Polytope]
    vertices: np.ndarray

    @property
    def vertex_form(self) -> bool:
        return self.region is None

    @property
    def n_facets(self) -> int:
        """Stored inequalities (0 in vertex form)."""
        return 0 if self.region is None else self.region.n_facets

    def contains(self, x, tol: float = 1e-9) -> bool:
        """Halfspace form: A x <= b + tol; vertex form: dist(x, conv(vertices)) <= tol."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if self.region is not None:
            return self.region.contains(x, tol)
        return bool(_in_hull(self.vertices, x[None, :], tol)[0])


def _in_hull(V, X, tol):
    """Rows of X within Euclidean distance tol of conv(rows of V): modemap.core.in_hull (Wolfe's
    algorithm, cpp/src/hull_distance.cpp), the one implementation of vertex-form membership."""
    from . import core

    X = np.atleast_2d(np.asarray(X, dtype=float))
    return np.asarray(core.in_hull(np.asarray(V, dtype=float), X, tol), dtype=bool)


@dataclass
class ModeSequenceMap:
    problem: MpcProblem
    sequences: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)

    def candidates(self, x, tol: float = 1e-9) -> list:
        """Indices of the stored sequences whose region contains x (the map Z_f(x)): halfspace
        entries by A x <= b + tol (vectorized), vertex-form entries by dist(x, conv(V)) <= tol."""
        return RegionStack(self.sequences, self.problem.n).containing(x, tol)

    @property
    def vertex_form(self) -> bool:
        """Some entry is stored by its vertices alone (the file is then format version 2)."""
        return any(s.region is None for s in self.sequences)


class RegionStack:
    """Membership of many stored regions of either form: the halfspace entries stacked in one
    PolytopeStack (one matrix product), the vertex-form entries through modemap.core.in_hull
    after their vertex box (exact for conv(vertices), relaxed by tol)."""

    def __init__(self, sequences, dim: int):
        sequences = list(sequences)
        self.count = len(sequences)
        self.halfspace = [k for k, s in enumerate(sequences) if s.region is not None]
        self.vertex = [k for k, s in enumerate(sequences) if s.region is None]
        self._stack = PolytopeStack([sequences[k].region for k in self.halfspace], dim)
        self._V = [np.asarray(sequences[k].vertices, dtype=float) for k in self.vertex]
        self._lo = [V.min(axis=0) for V in self._V]
        self._hi = [V.max(axis=0) for V in self._V]

    def membership(self, X, tol: float = 1e-9) -> np.ndarray:
        """Boolean (len(X), count): row i of X inside region k."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        out = np.zeros((X.shape[0], self.count), dtype=bool)
        if self.halfspace:
            out[:, self.halfspace] = self._stack.membership(X, tol)
        for j, k in enumerate(self.vertex):
            near = np.flatnonzero(np.all((X >= self._lo[j] - tol) & (X <= self._hi[j] + tol), axis=1))
            if near.size:
                out[near, k] = _in_hull(self._V[j], X[near], tol)
        return out

    def containing(self, x, tol: float = 1e-9) -> list:
        """Indices of the regions that contain the single point x, in order."""
        return [int(k) for k in np.flatnonzero(self.membership(x, tol)[0])]

    def covered(self, X, tol: float = 1e-9) -> np.ndarray:
        """Boolean len(X): row i of X inside some region. The halfspace entries in blocks of
        rows (the rows x facets products stay within ~16 MB), then the vertex-form entries on
        the rows no region has covered yet."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        out = np.zeros(X.shape[0], dtype=bool)
        if self.halfspace:
            block = max(1, int(2e6 // max(self._stack.A.shape[0], 1)))
            for i in range(0, X.shape[0], block):
                out[i:i + block] = np.any(self._stack.membership(X[i:i + block], tol), axis=1)
        for j in range(len(self.vertex)):
            open_ = np.flatnonzero(~out)
            if open_.size == 0:
                break
            near = open_[np.all((X[open_] >= self._lo[j] - tol) & (X[open_] <= self._hi[j] + tol),
                                axis=1)]
            if near.size:
                out[near] = _in_hull(self._V[j], X[near], tol)
        return out


def with_vertex_form(mmap: ModeSequenceMap) -> ModeSequenceMap:
    """The same map with every entry in vertex form (region None, the same vertices): the region
    becomes conv(vertices), which the format requires the halfspace region to contain (up to
    1e-6) and which the builder's regions equal. Written as format version 2."""
    seqs = [StoredSequence(s.z, None, np.array(s.vertices, dtype=float)) for s in mmap.sequences]
    return ModeSequenceMap(mmap.problem, seqs, dict(mmap.metadata))


def with_halfspace_form(mmap: ModeSequenceMap) -> ModeSequenceMap:
    """The same map with every vertex-form entry given halfspaces: the canonical facets of
    conv(vertices) (Qhull in a child process, modemap.convex_hull), the stored vertices kept.
    Written as format version 1 (when no entry is left in vertex form). ValueError naming the
    entry when a hull cannot be computed (e.g. vertices spanning less than R^n)."""
    from .convex_hull import HullFailure, canonical_hull, canonical_vertices, hull_server

    seqs = []
    for k, s in enumerate(mmap.sequences):
        if s.region is not None:
            seqs.append(s)
            continue
        V = canonical_vertices(s.vertices)
        try:
            eq, idx = hull_server().hull(V)
        except HullFailure as e:
            raise ValueError(f"sequence {k}: the hull of its {len(V)} vertices cannot be computed "
                             f"({str(e).splitlines()[0] if str(e) else 'Qhull failed'}), so it "
                             f"has no halfspace form (format version 1)") from None
        D, d = canonical_hull(canonical_vertices(V[idx]), eq)
        seqs.append(StoredSequence(s.z, Polytope(D, d), np.array(s.vertices, dtype=float)))
    return ModeSequenceMap(mmap.problem, seqs, dict(mmap.metadata))


def lowest_version(mmap: ModeSequenceMap) -> int:
    """The lowest map format version that can represent ``mmap`` (what the writer writes)."""
    return VERSION_VERTEX_FORM if mmap.vertex_form else VERSION


def version_refusal(version: int) -> str:
    """Why a reader refuses format ``version`` (the C++ reader's words are the same)."""
    if version == 0:
        return (f"map format version 0 does not exist (versions start at 1; this modemap reads "
                f"1..{FORMAT_VERSION})")
    return (f"map format version {version} is newer than this modemap reads "
            f"(1..{FORMAT_VERSION}); upgrade modemap")


def file_version(data: bytes) -> Optional[int]:
    """The format version in a map file's header (None if it has no modemap header)."""
    if len(data) < 12 or data[:8] != MAGIC:
        return None
    return struct.unpack_from("<I", data, 8)[0]


# writing ----------------------------------------------------------------------------------
def _matrix(buf, M):
    M = np.atleast_2d(np.asarray(M, dtype="<f8"))
    buf.write(struct.pack("<II", *M.shape))
    buf.write(np.ascontiguousarray(M).tobytes())


def _polytope(buf, P: Optional[Polytope], dim: int = 0):
    if P is None:  # vertex form (version 2): 0 rows
        buf.write(struct.pack("<II", 0, dim))
        return
    buf.write(struct.pack("<II", *P.A.shape))
    buf.write(np.ascontiguousarray(P.A, dtype="<f8").tobytes())
    buf.write(np.ascontiguousarray(P.b, dtype="<f8").tobytes())


def _string(buf, s: str):
    data = s.encode("utf-8")
    buf.write(struct.pack("<I", len(data)))
    buf.write(data)


def to_bytes(mmap: ModeSequenceMap, version: Optional[int] = None) -> bytes:
    """The file's bytes in the lowest format version that can represent the map (docs/
    versioning.md): version 1 when every entry has halfspaces (the bytes of a version-1 map are
    unchanged), version 2 when some entry is in vertex form. ``version`` asks for a given one
    (ValueError if it cannot hold the map or this modemap does not know it)."""
    prob = mmap.problem
    sys = prob.system
    n, m = sys.n, sys.m
    body = io.BytesIO()
    _string(body, json.dumps(mmap.metadata, sort_keys=True, default=_json_default))
    for md in sys.modes:
        _string(body, md.name)
        _matrix(body, md.A)
        _matrix(body, md.B)
        _matrix(body, md.c.reshape(n, 1))
        _polytope(body, md.domain)
    for M in (prob.Q, prob.R, prob.P, prob.K):
        _matrix(body, M)
    _polytope(body, prob.terminal_set)
    for s in mmap.sequences:
        if len(s.z) != prob.N:
            raise ValueError(f"sequence {s.z} has length {len(s.z)}, horizon is {prob.N}")
        body.write(struct.pack(f"<{prob.N}I", *s.z))
        V = np.asarray(s.vertices, dtype=float).reshape(-1, n)
        if s.region is None and V.shape[0] == 0:
            raise ValueError(f"sequence {s.z} is in vertex form without vertices")
        _polytope(body, s.region, n)
        _matrix(body, V)
    payload = body.getvalue()
    size = HEADER.size + len(payload) + 4
    version = lowest_version(mmap) if version is None else version
    if version not in VERSIONS:
        raise ValueError(version_refusal(version))
    if version < lowest_version(mmap):
        raise ValueError(f"map format version {version} cannot hold this map: it has vertex-form "
                         f"regions (version {VERSION_VERTEX_FORM}); convert them first "
                         f"(with_halfspace_form)")
    head = HEADER.pack(MAGIC, version, 0, size, n, m, sys.n_modes, prob.N, len(mmap.sequences), 0)
    data = head + payload
    return data + struct.pack("<I", zlib.crc32(data) & 0xFFFFFFFF)


def write_map(mmap: ModeSequenceMap, path, version: Optional[int] = None) -> int:
    """Write atomically (temporary file in the same folder, then rename). Returns the size.
    ``version``: as in ``to_bytes`` (default: the lowest that can represent the map)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        pass
    else:
        if not stat.S_ISREG(st.st_mode):   # the rename would replace a device, FIFO, ...
            raise MapFileError(f"{path} exists and is not a regular file; refusing to replace it")
    data = to_bytes(mmap, version)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; a map is an ordinary shared file
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return len(data)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    raise TypeError(f"cannot store {type(o).__name__} in map metadata")


# reading ----------------------------------------------------------------------------------
class _Reader:
    def __init__(self, data: bytes, end: int):
        self.data, self.pos, self.end = data, HEADER.size, end

    def fail(self, what, offset=None):
        raise MapFileError(f"map file invalid at byte {self.pos if offset is None else offset}: {what}")

    def take(self, nbytes, what):
        if nbytes < 0 or self.pos + nbytes > self.end:
            self.fail(f"truncated: {what} needs {nbytes} bytes, {self.end - self.pos} remain")
        out = self.data[self.pos:self.pos + nbytes]
        self.pos += nbytes
        return out

    def u32s(self, count, what):
        return struct.unpack(f"<{count}I", self.take(4 * count, what))

    def f64s(self, count, what):
        at = self.pos
        arr = np.frombuffer(self.take(8 * count, what), dtype="<f8").astype(float)
        if not np.all(np.isfinite(arr)):
            self.fail(f"non-finite number in {what}", at)
        if arr.size and float(np.max(np.abs(arr))) > MAX_MAGNITUDE:
            self.fail(f"number {float(arr[np.argmax(np.abs(arr))]):.3g} in {what} exceeds the bound "
                      f"1e12 in magnitude", at)
        return arr

    def matrix(self, what, rows=None, cols=None):
        at = self.pos
        r, c = self.u32s(2, f"{what} dimensions")
        if (rows is not None and r != rows) or (cols is not None and c != cols):
            self.fail(f"{what} is {r}x{c}, expected {rows if rows is not None else '*'}x"
                      f"{cols if cols is not None else '*'}", at)
        return self.f64s(r * c, what).reshape(r, c)

    def polytope(self, what, dim, vertex_form=False):
        """The polytope at the current position; with vertex_form (a version-2 region) 0 rows
        are allowed and give (None, offset)."""
        at = self.pos
        r, c = self.u32s(2, f"{what} dimensions")
        if c != dim:
            self.fail(f"{what} is a polytope in R^{c}, expected R^{dim}", at)
        if r == 0:
            if vertex_form:
                return None, at
            self.fail(f"{what} is empty (no inequalities)", at)
        A = self.f64s(r * c, what).reshape(r, c)
        b = self.f64s(r, what)
        return Polytope(A, b), at

    def string(self, what):
        (k,) = self.u32s(1, f"{what} length")
        at = self.pos
        raw = self.take(k, what)
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            self.fail(f"{what} is not valid UTF-8", at)


_STRING = re.compile(r'"(?:[^"\\]|\\.)*"?', re.S)
_TOKEN = re.compile(r'[\[\]{}]|[-0-9][-+.eE0-9]*')


def _scan_metadata(text: str):
    """The lexical pre-scan of the metadata rules (same as the C++ reader): nesting depth and
    number length, before the JSON parser runs. Returns the reason or None."""
    depth = 0
    for tok in _TOKEN.finditer(_STRING.sub('""', text)):
        t = tok.group()
        if t in "{[":
            depth += 1
            if depth > MAX_JSON_DEPTH:
                return f"metadata nested deeper than {MAX_JSON_DEPTH} levels"
        elif t in "}]":
            depth -= 1
        elif len(t) > MAX_JSON_NUMBER_LENGTH:
            return (f"metadata has a number of {len(t)} characters (at most "
                    f"{MAX_JSON_NUMBER_LENGTH})")
    return None


def _finite_float(text):
    v = float(text)
    if not np.isfinite(v):
        raise ValueError("metadata has a number out of range")
    return v


def _no_constant(name):
    raise ValueError(f"metadata is not JSON ({name} is not a JSON number)")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_metadata(meta, n: int, m: int):
    """Schema of the keys the readers use; the reason or None."""
    if not isinstance(meta, dict):
        return "metadata is not a JSON object"
    name = meta.get("system")
    if name is not None and not isinstance(name, str):
        return 'metadata "system" is not a string'
    h = meta.get("sampling_period_s")
    if h is not None:
        if not _is_number(h):
            return 'metadata "sampling_period_s" is not a number'
        if not MIN_SAMPLING_PERIOD <= h <= MAX_SAMPLING_PERIOD:
            return (f'metadata "sampling_period_s" = {float(h):.6g} s is outside '
                    f"[{MIN_SAMPLING_PERIOD:g}, {MAX_SAMPLING_PERIOD:g}] s")
    why = _check_parameters(meta.get("parameters"), n)
    if why is not None:
        return why
    box = meta.get("sample_box")
    if box is not None:
        if not isinstance(box, dict):
            return 'metadata "sample_box" is not an object {"lower": [...], "upper": [...]}'
        for key in ("lower", "upper"):
            v = box.get(key)
            if not isinstance(v, list) or len(v) != n:
                return f'metadata "sample_box" needs "{key}": a list of {n} numbers'
            if not all(_is_number(e) for e in v):
                return f'metadata "sample_box" "{key}" holds a non-number'
        for i, (lo, hi) in enumerate(zip(box["lower"], box["upper"])):
            if not lo <= hi:
                return f'metadata "sample_box" has lower > upper in coordinate {i + 1}'
    for key, dim in (("state_names", n), ("input_names", m)):
        names = meta.get(key)
        if names is None:
            continue
        if not isinstance(names, list) or len(names) != dim or not all(isinstance(v, str) for v in names):
            return f'metadata "{key}" is not a list of {dim} strings'
        for i, v in enumerate(names):
            if not 1 <= len(v) <= MAX_COORDINATE_NAME:
                return (f'metadata "{key}" entry {i + 1} has {len(v)} characters (1 to '
                        f"{MAX_COORDINATE_NAME})")
    return None


def _check_parameters(par, n: int):
    """metadata "parameters" of a parametric map (docs/parametric.md): {"names": [p strings],
    "lower": [p], "upper": [p], "nominal": [p]}, 1 <= p < n (theta the last p coordinates of the
    stored state), lower < upper, nominal in the box. The reason or None."""
    if par is None:
        return None
    if not isinstance(par, dict):
        return 'metadata "parameters" is not an object {"names", "lower", "upper", "nominal"}'
    names = par.get("names")
    if not isinstance(names, list) or not 1 <= len(names) < n:
        return f'metadata "parameters" needs "names": a list of 1 to {n - 1} strings'
    if not all(isinstance(v, str) and 0 < len(v) <= MAX_COORDINATE_NAME for v in names):
        return (f'metadata "parameters" "names" must be strings of 1 to {MAX_COORDINATE_NAME} '
                f'characters')
    p = len(names)
    for key in ("lower", "upper", "nominal"):
        v = par.get(key)
        if not isinstance(v, list) or len(v) != p or not all(_is_number(e) for e in v):
            return f'metadata "parameters" needs "{key}": a list of {p} numbers'
    for k in range(p):
        lo, hi, nom = par["lower"][k], par["upper"][k], par["nominal"][k]
        if not (lo < hi and lo <= nom <= hi):
            return (f'metadata "parameters": parameter {k + 1} needs lower < upper and the '
                    f'nominal value inside')
    return None


def _parse_metadata(text: str, n: int, m: int):
    at = HEADER.size + 4
    why = _scan_metadata(text)
    if why is None:
        try:
            meta = json.loads(text, parse_float=_finite_float, parse_constant=_no_constant)
            json.dumps(meta, ensure_ascii=False).encode("utf-8")  # lone surrogates (\ud800)
        except json.JSONDecodeError as e:
            why = f"metadata is not JSON ({e})"
        except (ValueError, UnicodeEncodeError, RecursionError) as e:
            why = str(e) if isinstance(e, ValueError) and str(e).startswith("metadata") else \
                f"metadata is not JSON ({type(e).__name__}: {e})"
        else:
            why = _check_metadata(meta, n, m)
    if why is not None:
        raise MapFileError(f"map file invalid at byte {at}: {why}")
    return meta


def _check_cost(M, what, definite, at):
    scale = max(1.0, float(np.max(np.abs(M))))
    if float(np.max(np.abs(M - M.T))) > SYMMETRY_TOL * scale:
        raise MapFileError(f"map file invalid at byte {at}: {what} is not symmetric")
    ev = np.linalg.eigvalsh(0.5 * (M + M.T))
    lo, hi = float(ev[0]), float(ev[-1])
    if definite and not (lo > 0 and lo > PD_MIN_RATIO * hi):
        raise MapFileError(f"map file invalid at byte {at}: {what} is not positive definite "
                           f"(smallest eigenvalue {lo:.3g})")
    if not definite and lo < -PSD_TOL * max(1.0, hi):
        raise MapFileError(f"map file invalid at byte {at}: {what} is not positive semidefinite "
                           f"(smallest eigenvalue {lo:.3g})")


def _feasible(P: Polytope) -> bool:
    """{x | A x <= b} nonempty (an LP; the C++ reader solves min |x|^2 on it with DAQP)."""
    from .polytope import solve_lp

    status, _, _ = solve_lp(np.zeros(P.dim), P.A, P.b)
    return status != "infeasible"


def from_bytes(data: bytes) -> ModeSequenceMap:
    if len(data) < HEADER.size + 4:
        raise MapFileError(f"map file truncated at byte 0: {len(data)} bytes, the header and checksum alone "
                           f"need {HEADER.size + 4}")
    magic, version, flags, size, n, m, s, N, nseq, reserved = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise MapFileError(f"map file invalid at byte 0: wrong magic {magic!r}, expected {MAGIC!r}")
    if version not in VERSIONS:
        raise MapFileError(f"map file invalid at byte 8: {version_refusal(version)}")
    if size != len(data):
        kind = "truncated" if len(data) < size else "has trailing bytes"
        raise MapFileError(f"map file {kind}: header at byte 16 says {size} bytes, file has {len(data)}")
    (crc,) = struct.unpack_from("<I", data, size - 4)
    actual = zlib.crc32(data[:size - 4]) & 0xFFFFFFFF
    if crc != actual:
        raise MapFileError(f"map file invalid at byte {size - 4}: checksum mismatch (stored "
                           f"{crc:08x}, computed {actual:08x})")
    for off, val, what in ((12, flags, "flags"), (44, reserved, "reserved")):
        if val != 0:
            raise MapFileError(f"map file invalid at byte {off}: {what} = {val}, must be 0")
    for off, val, what in ((24, n, "n"), (28, m, "m"), (32, s, "n_modes"), (36, N, "horizon")):
        if val < 1:
            raise MapFileError(f"map file invalid at byte {off}: {what} = {val}, must be >= 1")
    rd = _Reader(data, size - 4)
    metadata = _parse_metadata(rd.string("metadata"), n, m)
    modes = []
    for i in range(s):
        name = rd.string(f"mode {i + 1} name")
        A = rd.matrix(f"mode {i + 1} A", n, n)
        B = rd.matrix(f"mode {i + 1} B", n, m)
        c = rd.matrix(f"mode {i + 1} c", n, 1).reshape(-1)
        dom, dat = rd.polytope(f"mode {i + 1} domain", n + m)
        if not _feasible(dom):
            rd.fail(f"mode {i + 1} domain is empty (infeasible inequalities)", dat)
        modes.append(Mode(A, B, c, dom, name))
    # The guarantees rest on a convex cost: Q, P symmetric PSD, R symmetric PD.
    costs = {}
    for what, dim, definite in (("Q", n, False), ("R", m, True), ("P", n, False)):
        at = rd.pos
        costs[what] = rd.matrix(what, dim, dim)
        _check_cost(costs[what], what, definite, at)
    Q, R, P = costs["Q"], costs["R"], costs["P"]
    K = rd.matrix("K", m, n)
    Xg, gat = rd.polytope("terminal set", n)
    if not _feasible(Xg):
        rd.fail("terminal set is empty (infeasible inequalities)", gat)
    period = metadata.get("sampling_period_s")
    system = PwaSystem(modes, name=metadata.get("system") or "pwa", validate=False,
                       simplify_domains=False,
                       sampling_period=None if period is None else float(period),
                       state_names=metadata.get("state_names"),
                       input_names=metadata.get("input_names"))
    box = metadata.get("sample_box")
    sample_box = None if box is None else (np.array(box["lower"], dtype=float),
                                           np.array(box["upper"], dtype=float))
    par = metadata.get("parameters")
    params = None if par is None else ParameterSpace(
        tuple(par["names"]), np.array(par["lower"], dtype=float),
        np.array(par["upper"], dtype=float), np.array(par["nominal"], dtype=float),
        n - len(par["names"]))
    problem = MpcProblem(system, N, Q, R, P, K, Xg, sample_box, system.name, parameters=params)
    seqs = []
    for k in range(nseq):
        at = rd.pos
        z = rd.u32s(N, f"sequence {k} modes")
        if max(z) >= s:
            rd.fail(f"sequence {k} uses mode index {max(z)}, the system has {s} modes", at)
        region, rat = rd.polytope(f"sequence {k} region", n,
                                  vertex_form=version >= VERSION_VERTEX_FORM)
        vat = rd.pos
        V = rd.matrix(f"sequence {k} vertices", None, n)
        if V.shape[0] == 0:
            rd.fail(f"sequence {k} region has no vertices", vat)
        if region is None:  # vertex form: conv(V), nonempty by its >= 1 vertex
            seqs.append(StoredSequence(tuple(int(i) for i in z), None, V))
            continue
        # Bounded cost: the vertex check multiplies every vertex by every row.
        rows = region.A.shape[0]
        if rows * V.shape[0] * n > VERTEX_WORK_PER_BYTE * (rd.pos - rat):
            rd.fail(f"sequence {k} region: {rows} rows x {V.shape[0]} vertices x n = {n} exceeds the "
                    f"check budget of {VERTEX_WORK_PER_BYTE} multiply-adds per byte of the region", rat)
        step = max(1, _VERTEX_CHUNK // max(rows, 1))
        viol = max(float(np.max(V[i:i + step] @ region.A.T - region.b))
                   for i in range(0, V.shape[0], step))
        if viol > VERTEX_TOL:
            rd.fail(f"sequence {k} region is empty or inconsistent: a vertex violates it by {viol:.3g}",
                    vat)
        seqs.append(StoredSequence(tuple(int(i) for i in z), region, V))
    if rd.pos != size - 4:
        rd.fail(f"{size - 4 - rd.pos} unexpected bytes before the checksum")
    return ModeSequenceMap(problem, seqs, metadata)


def read_map(path) -> ModeSequenceMap:
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise MapFileError(f"map file {path} does not exist") from None
    except OSError as e:
        raise MapFileError(f"map file {path} cannot be opened ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise MapFileError(f"map file {path} is not a regular file")
    if st.st_size > MAX_FILE_SIZE:
        raise MapFileError(f"map file {path} has {st.st_size} bytes, more than the limit of 1 GiB")
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_SIZE + 1)
    except OSError as e:
        raise MapFileError(f"map file {path} cannot be read ({e.strerror})") from None
    try:
        return from_bytes(data)
    except MapFileError as e:
        raise MapFileError(f"{path}: {e}") from None
