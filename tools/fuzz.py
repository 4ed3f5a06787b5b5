#!/usr/bin/env python3
"""Fuzz the parsers of untrusted input (issues 11, 26): the C++ map loader and the strict LCM
decoders with libFuzzer (clang, ASan + UBSan), the Python map reader with atheris (differential
against the C++ reader), and the controller's state input rule (cpp/programs/state_filter.hpp,
its invariants in state_order_check.hpp) with libFuzzer. The seed corpus is the crafted-file
corpus of tests/hostile_maps.py with the reference maps of both format versions (tests/data;
version 2: vertex form), one encoded message of each LCM type, random state sequences; the map
targets report how often they loaded a vertex-form map (a run that never does fails). New inputs
go to build/fuzz/corpus/<target>/, crashes to build/fuzz/artifacts/.

    .venv/bin/python tools/fuzz.py                 # every target, 60 s each
    .venv/bin/python tools/fuzz.py map --seconds 600
    .venv/bin/python tools/fuzz.py --list

The test suite runs each target for a few seconds (tests/test_fuzz.py). Exit code 0 when no target
found a bug, 1 otherwise (the reproducer's path is printed), 2 on a set-up error."""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "build" / "fuzz"
DEPS = Path(os.environ.get("MODEMAP_DEPS_PREFIX", ROOT / ".cache" / "deps" / "install"))
TARGETS = {
    "map": "C++ map loader modemap::ParseMap (libFuzzer)",
    "lcm": "strict LCM decoders of state_t, command_t, push_t (libFuzzer)",
    "python": "Python map reader, differential against modemap.core.parse_map (atheris)",
    "order": "the controller's state input rule, cpp/programs/state_filter.hpp (libFuzzer)",
}
# Branches each target must reach in a run (a "[reached] WHAT: N" line on its stderr): format
# version 2, the vertex form, in both readers.
REACHED = {"map": "vertex-form map loaded", "python": "vertex-form map loaded by both readers"}
MAX_LEN = 65536


def log(msg):
    print(f"[fuzz] {msg}", file=sys.stderr, flush=True)


def _clang():
    for c in ("clang++", "clang++-14"):
        if shutil.which(c):
            return c
    raise SystemExit("fuzz: clang++ not found; run tools/setup.sh (Debian clang, libclang-rt-14-dev)")


def _lcm_headers() -> Path:
    gen = OUT / "lcmtypes"
    types = sorted((ROOT / "lcm_types").glob("*.lcm"))
    stamp = gen / ".stamp"
    want = "".join(p.read_text() for p in types)
    if not stamp.is_file() or stamp.read_text() != want:
        gen.mkdir(parents=True, exist_ok=True)
        lcm_gen = shutil.which("lcm-gen")
        if not lcm_gen:
            raise SystemExit("fuzz: lcm-gen not found; run tools/setup.sh (liblcm-bin)")
        subprocess.run([lcm_gen, "--cpp", "--cpp-hpath", str(gen), *map(str, types)], check=True,
                       capture_output=True)
        stamp.write_text(want)
    return gen


def build(target: str) -> Path:
    exe = OUT / f"{target}_fuzz"
    cxx = _clang()
    flags = ["-std=c++17", "-O1", "-g", "-fsanitize=fuzzer,address,undefined",
             "-fno-sanitize-recover=undefined", "-I", str(ROOT / "cpp" / "include"),
             "-I", "/usr/include/eigen3", "-DEIGEN_NO_DEBUG"]
    if target == "map":
        srcs = [ROOT / "tests" / "fuzz" / "map_file_fuzz.cpp", ROOT / "cpp" / "src" / "map_file.cpp",
                ROOT / "cpp" / "src" / "hull_distance.cpp"]
        flags += ["-I", str(DEPS / "include" / "daqp")]
        libs = [str(DEPS / "lib" / "libdaqp.a"), "-lm"]
    elif target == "order":
        srcs = [ROOT / "tests" / "fuzz" / "state_order_fuzz.cpp"]
        flags += ["-I", str(ROOT / "cpp" / "programs")]
        libs = []
    else:
        srcs = [ROOT / "tests" / "fuzz" / "lcm_decode_fuzz.cpp"]
        flags += ["-I", str(ROOT / "cpp" / "programs"), "-I", str(_lcm_headers())]
        libs = []
    newest = max(p.stat().st_mtime for p in srcs + [ROOT / "cpp" / "programs" / "lcm_util.hpp",
                                                   ROOT / "cpp" / "programs" / "state_filter.hpp",
                                                   ROOT / "cpp" / "programs" / "state_order_check.hpp",
                                                   ROOT / "cpp" / "include" / "modemap" / "map_file.hpp"])
    if exe.is_file() and exe.stat().st_mtime > newest:
        return exe
    OUT.mkdir(parents=True, exist_ok=True)
    log(f"building {exe.name} with {cxx}")
    r = subprocess.run(["nice", cxx, *flags, *map(str, srcs), *libs, "-o", str(exe)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        sys.stderr.write(r.stderr[-4000:])
        raise SystemExit(2)
    return exe


def seed_corpus(target: str) -> Path:
    """build/fuzz/corpus/<target>: the crafted files (tests/hostile_maps.py) or encoded messages,
    added to whatever earlier runs left there."""
    d = OUT / "corpus" / target
    d.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, str(ROOT / "tests"))
    if target in ("map", "python"):
        import hostile_maps

        for name, data, _ in hostile_maps.cases():
            if len(data) <= MAX_LEN:
                (d / f"seed-{name}").write_bytes(data)
        # the committed reference maps of both format versions (version 2: vertex form)
        for p in sorted((ROOT / "tests" / "data").glob("*.modemap")):
            (d / f"seed-{p.stem}").write_bytes(p.read_bytes())
    elif target == "order":
        import random

        rng = random.Random(26)
        for k in range(8):  # genuine states among forgeries, and (0xff) arbitrary sequences
            head = b"\xff" if k >= 6 else b""
            body = b"".join(bytes([0 if i % 3 == 0 else rng.randrange(256)])
                            + rng.randbytes(25) for i in range(60))
            (d / f"seed-{k}").write_bytes(head + body)
    else:
        sys.path.insert(0, str(ROOT / "python"))
        from modemap import lcm_loop

        t = lcm_loop.lcm_types()
        c = t.command_t()
        c.seq, c.state_seq, c.m, c.u, c.source = 3, 2, 2, [0.5, -1.0], 0
        seeds = {"state": b"\x00" + lcm_loop.encode_state([0.1, -0.2, 3.0], seq=7),
                 "command": b"\x01" + c.encode(),
                 "push": b"\x02" + lcm_loop.encode_push([0.0, 0.3])}
        for name, data in seeds.items():
            (d / f"seed-{name}").write_bytes(data)
    return d


def run(target: str, seconds: float, rss_mb: int) -> dict:
    corpus = seed_corpus(target)
    art = OUT / "artifacts" / target
    art.mkdir(parents=True, exist_ok=True)
    opts = [f"-max_total_time={max(1, int(seconds))}", f"-rss_limit_mb={rss_mb}", "-timeout=10",
            f"-max_len={MAX_LEN}", f"-artifact_prefix={art}/", "-print_final_stats=1"]
    if target == "python":
        try:
            import atheris  # noqa: F401
        except ImportError:
            raise SystemExit("fuzz: atheris is not installed; run tools/setup.sh") from None
        cmd = [sys.executable, str(ROOT / "tests" / "fuzz" / "map_reader_atheris.py"), str(corpus), *opts]
    else:
        cmd = [str(build(target)), str(corpus), *opts]
    log(f"{target}: {TARGETS[target]}, {seconds:g} s")
    r = subprocess.run(["nice", *cmd], capture_output=True, text=True, timeout=seconds + 600)
    out = r.stdout + r.stderr
    m = re.search(r"Done (\d+) runs in (\d+) second", out)
    runs = int(m.group(1)) if m else 0
    covs = re.findall(r"\bcov: (\d+)", out)
    cov = int(covs[-1]) if covs else 0
    crash = re.search(r"(Test unit written to|artifact_prefix.*?)(\S+)", out)
    res = {"target": target, "rc": r.returncode, "runs": runs, "seconds": seconds, "cov": cov,
           "corpus": len(list(corpus.iterdir())), "tail": out[-3000:]}
    if target in REACHED:
        hits = re.findall(rf"\[reached\] {re.escape(REACHED[target])}: (\d+)", out)
        res["reached"] = int(hits[-1]) if hits else 0
    if r.returncode != 0:
        res["artifact"] = crash.group(2) if crash else None
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("targets", nargs="*", choices=[[], *TARGETS], metavar="TARGET",
                   help=f"one or more of {', '.join(TARGETS)} (default: all)")
    p.add_argument("--seconds", type=float, default=60.0, help="per target (default 60)")
    p.add_argument("--rss-limit-mb", type=int, default=2048,
                   help="an input that makes the target use more is a bug (default 2048)")
    p.add_argument("--list", action="store_true", help="list the targets")
    args = p.parse_args(argv)
    if args.list:
        for k, v in TARGETS.items():
            print(f"{k:8s} {v}")
        return 0
    if not args.seconds > 0:
        p.error("--seconds must be > 0")
    bad = 0
    print(f"{'target':8s} {'runs':>10s} {'seconds':>8s} {'corpus':>7s} {'cov':>6s}  result")
    for t in args.targets or list(TARGETS):
        r = run(t, args.seconds, args.rss_limit_mb)
        # a target with no coverage feedback fuzzes blind (uninstrumented code): a defect too
        # and a map target that never loaded a vertex-form map (format version 2) missed its branch
        reached = r.get("reached", 1) > 0
        ok = r["rc"] == 0 and r["cov"] > 0 and reached
        bad += not ok
        verdict = ("ok" if ok else "BUG: " + str(r.get("artifact")) if r["rc"] != 0
                   else "BLIND: no coverage feedback (is the target instrumented?)" if not r["cov"]
                   else f"MISSED: never reached '{REACHED[t]}'")
        if "reached" in r:
            verdict += f" ({REACHED[t]}: {r['reached']})"
        print(f"{t:8s} {r['runs']:>10d} {r['seconds']:>8g} {r['corpus']:>7d} {r['cov']:>6d}  "
              f"{verdict}", flush=True)
        if not ok:
            sys.stderr.write(r["tail"])
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
