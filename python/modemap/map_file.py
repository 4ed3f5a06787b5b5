"""Writer and reader of the binary map file; the format is specified in docs/map-format.md."""
from __future__ import annotations

import io
import json
import os
import struct
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .polytope import Polytope, PolytopeStack
from .problem import MpcProblem
from .pwa import Mode, PwaSystem

MAGIC = b"MODEMAP\x00"
VERSION = 1
HEADER = struct.Struct("<8sIIQIIIIII")  # 48 bytes
VERTEX_TOL = 1e-6


class MapFileError(ValueError):
    """A map file that does not follow docs/map-format.md; the message names the byte offset."""


@dataclass
class StoredSequence:
    """One entry of the map: mode sequence z (0-based) with its inner approximation of X_f^z."""

    z: tuple
    region: Polytope
    vertices: np.ndarray


@dataclass
class ModeSequenceMap:
    problem: MpcProblem
    sequences: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)

    def candidates(self, x, tol: float = 1e-9) -> list:
        """Indices of the stored sequences whose region contains x (the map Z_f(x))."""
        return PolytopeStack([s.region for s in self.sequences], self.problem.n).containing(x, tol)


# writing ----------------------------------------------------------------------------------
def _matrix(buf, M):
    M = np.atleast_2d(np.asarray(M, dtype="<f8"))
    buf.write(struct.pack("<II", *M.shape))
    buf.write(np.ascontiguousarray(M).tobytes())


def _polytope(buf, P: Polytope):
    buf.write(struct.pack("<II", *P.A.shape))
    buf.write(np.ascontiguousarray(P.A, dtype="<f8").tobytes())
    buf.write(np.ascontiguousarray(P.b, dtype="<f8").tobytes())


def _string(buf, s: str):
    data = s.encode("utf-8")
    buf.write(struct.pack("<I", len(data)))
    buf.write(data)


def to_bytes(mmap: ModeSequenceMap) -> bytes:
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
        _polytope(body, s.region)
        _matrix(body, np.asarray(s.vertices).reshape(-1, n))
    payload = body.getvalue()
    size = HEADER.size + len(payload) + 4
    head = HEADER.pack(MAGIC, VERSION, 0, size, n, m, sys.n_modes, prob.N, len(mmap.sequences), 0)
    data = head + payload
    return data + struct.pack("<I", zlib.crc32(data) & 0xFFFFFFFF)


def write_map(mmap: ModeSequenceMap, path) -> int:
    """Write atomically (temporary file in the same folder, then rename). Returns the size."""
    data = to_bytes(mmap)
    path = Path(path)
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
        return arr

    def matrix(self, what, rows=None, cols=None):
        at = self.pos
        r, c = self.u32s(2, f"{what} dimensions")
        if (rows is not None and r != rows) or (cols is not None and c != cols):
            self.fail(f"{what} is {r}x{c}, expected {rows if rows is not None else '*'}x"
                      f"{cols if cols is not None else '*'}", at)
        return self.f64s(r * c, what).reshape(r, c)

    def polytope(self, what, dim):
        at = self.pos
        r, c = self.u32s(2, f"{what} dimensions")
        if c != dim:
            self.fail(f"{what} is a polytope in R^{c}, expected R^{dim}", at)
        if r == 0:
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


def from_bytes(data: bytes) -> ModeSequenceMap:
    if len(data) < HEADER.size + 4:
        raise MapFileError(f"map file truncated: {len(data)} bytes, the header and checksum alone "
                           f"need {HEADER.size + 4}")
    magic, version, flags, size, n, m, s, N, nseq, _ = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise MapFileError(f"map file invalid at byte 0: wrong magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise MapFileError(f"map file invalid at byte 8: format version {version}, this reader "
                           f"supports {VERSION}")
    if size != len(data):
        kind = "truncated" if len(data) < size else "has trailing bytes"
        raise MapFileError(f"map file {kind}: header at byte 16 says {size} bytes, file has {len(data)}")
    (crc,) = struct.unpack_from("<I", data, size - 4)
    actual = zlib.crc32(data[:size - 4]) & 0xFFFFFFFF
    if crc != actual:
        raise MapFileError(f"map file invalid at byte {size - 4}: checksum mismatch (stored "
                           f"{crc:08x}, computed {actual:08x})")
    for off, val, what in ((24, n, "n"), (28, m, "m"), (32, s, "n_modes"), (36, N, "horizon")):
        if val < 1:
            raise MapFileError(f"map file invalid at byte {off}: {what} = {val}, must be >= 1")
    rd = _Reader(data, size - 4)
    try:
        metadata = json.loads(rd.string("metadata"))
    except json.JSONDecodeError as e:
        raise MapFileError(f"map file invalid at byte {HEADER.size + 4}: metadata is not JSON ({e})")
    if not isinstance(metadata, dict):
        raise MapFileError(f"map file invalid at byte {HEADER.size + 4}: metadata is not a JSON object")
    modes = []
    for i in range(s):
        name = rd.string(f"mode {i + 1} name")
        A = rd.matrix(f"mode {i + 1} A", n, n)
        B = rd.matrix(f"mode {i + 1} B", n, m)
        c = rd.matrix(f"mode {i + 1} c", n, 1).reshape(-1)
        dom, _ = rd.polytope(f"mode {i + 1} domain", n + m)
        modes.append(Mode(A, B, c, dom, name))
    Q = rd.matrix("Q", n, n)
    R = rd.matrix("R", m, m)
    P = rd.matrix("P", n, n)
    K = rd.matrix("K", m, n)
    Xg, _ = rd.polytope("terminal set", n)
    period = metadata.get("sampling_period_s")
    system = PwaSystem(modes, name=metadata.get("system", "pwa"), validate=False,
                       simplify_domains=False,
                       sampling_period=float(period) if isinstance(period, (int, float)) else None)
    box = metadata.get("sample_box")
    sample_box = (np.array(box["lower"]), np.array(box["upper"])) if box else None
    problem = MpcProblem(system, N, Q, R, P, K, Xg, sample_box, system.name)
    seqs = []
    for k in range(nseq):
        at = rd.pos
        z = rd.u32s(N, f"sequence {k} modes")
        if max(z) >= s:
            rd.fail(f"sequence {k} uses mode index {max(z)}, the system has {s} modes", at)
        region, _ = rd.polytope(f"sequence {k} region", n)
        vat = rd.pos
        V = rd.matrix(f"sequence {k} vertices", None, n)
        if V.shape[0] == 0:
            rd.fail(f"sequence {k} region has no vertices", vat)
        viol = float(np.max(V @ region.A.T - region.b))
        if viol > VERTEX_TOL:
            rd.fail(f"sequence {k} region is empty or inconsistent: a vertex violates it by {viol:.3g}",
                    vat)
        seqs.append(StoredSequence(tuple(int(i) for i in z), region, V))
    if rd.pos != size - 4:
        rd.fail(f"{size - 4 - rd.pos} unexpected bytes before the checksum")
    return ModeSequenceMap(problem, seqs, metadata)


def read_map(path) -> ModeSequenceMap:
    path = Path(path)
    if not path.is_file():
        raise MapFileError(f"map file {path} does not exist")
    try:
        return from_bytes(path.read_bytes())
    except MapFileError as e:
        raise MapFileError(f"{path}: {e}") from None
