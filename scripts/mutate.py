"""Mutation testing of the numerical core and the wire decoders (`make mutate`).

cosmic-ray (config: mutate.toml) writes each mutant into its module file in
place and runs `python scripts/mutate.py test` once per mutant. This script:

  run     checks that the focused tests pass on the pristine sources while
          filling a numba cache for them, makes a cosmic-ray session of the
          chosen modules with mutate.toml's operators (optionally a seeded
          sample of N mutants per module), executes it and reports.
  test    (cosmic-ray's test-command) finds the mutated module by its hash,
          runs that module's focused tests (-x) with a private copy of the
          numba cache that lacks the mutated module and every module importing
          it: numba keys a cache entry on its own file's stamp only, so a kernel
          that inlined a mutated kernel of another file would otherwise load
          stale; the rest loads from cache instead of compiling (~30 s cold).
  report  prints the counts and every survivor of a session again.

Everything goes to out/mutate/.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "src" / "posedot"
SERVICE = ROOT / "service" / "posedot_service"
OUT = ROOT / "out" / "mutate"
CONFIG = ROOT / "mutate.toml"

CORE = [
    "tests/test_robustness.py",
    "tests/test_uncertainty.py",
    "tests/test_window_edges.py",
    "tests/test_paper_exact.py",
    "tests/test_imu.py",
    "tests/test_properties.py",
    "tests/test_real_data.py",
    "tests/test_analytic.py",
]
STREAM = ["tests/test_streaming.py"]
# the focused tests of each mutated module, quick and most telling first (pytest -x stops at the first failure)
TESTS = {
    "regression": CORE + STREAM,
    "solve": CORE + STREAM,
    "uncertainty": CORE,
    "window_stream": ["tests/test_robustness.py", "tests/test_window_edges.py", *STREAM, "tests/test_multistream.py"],
    "samples": ["tests/test_robustness.py", "tests/test_window_edges.py", *STREAM, "tests/test_multistream.py"],
    "timebase": CORE + STREAM,
    "windows": CORE + STREAM,
    "batch": CORE,
    "quaternion": CORE,
    "validation": CORE + STREAM,
    "multistream": ["tests/test_robustness.py", "tests/test_window_edges.py", *STREAM, "tests/test_multistream.py"],
    "streaming": ["tests/test_robustness.py", "tests/test_window_edges.py", *STREAM, "tests/test_multistream.py"],
    "wire": ["tests/test_wire.py", "tests/test_fastwire.py"],
    "fastwire": ["tests/test_fastwire.py", "tests/test_wire.py"],
    "msgbits": ["tests/test_fastwire.py", "tests/test_wire.py"],
    "fastpack": ["tests/test_fastwire.py", "tests/test_wire.py"],
}
PYTEST = ["-x", "-q", "-p", "no:cacheprovider", "--hypothesis-seed=0", "-o", "addopts="]


def path_of(module: str) -> Path:
    """The file of a mutated module: the core's, or the service's wire codecs."""
    return (SERVICE if module in ("wire", "fastwire", "msgbits", "fastpack") else SRC) / f"{module}.py"


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def importers(module: str) -> set[str]:
    """module and every module of its package importing it, directly or not."""
    deps = {}
    for f in path_of(module).parent.glob("*.py"):
        text = f.read_text()
        deps[f.stem] = set(re.findall(r"^from \.(\w+) import", text, re.M))
        deps[f.stem] |= {n.strip() for line in re.findall(r"^from \. import (.+)$", text, re.M) for n in line.split(",")}
    out = {module}
    while True:
        more = {m for m, d in deps.items() if d & out} - out
        if not more:
            return out
        out |= more


def env_for(cache: Path) -> dict:
    # this tree's sources first: `make mutate` runs in a worktree of HEAD, not the editable install's tree
    path = os.pathsep.join([str(ROOT / "src"), str(ROOT / "service"), os.environ.get("PYTHONPATH", "")])
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), POSEDOT_KERNEL_CACHE="plain", PYTHONDONTWRITEBYTECODE="1", PYTHONPATH=path)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def pytest(tests, cache: Path, quiet=True) -> tuple[int, float]:
    t0 = time.perf_counter()
    rc = subprocess.run([sys.executable, "-m", "pytest", *PYTEST, *tests], cwd=ROOT, env=env_for(cache),
                        stdout=subprocess.DEVNULL if quiet else None).returncode
    return rc, time.perf_counter() - t0


def cache_without(base: Path, modules: set[str]) -> Path:
    """A private copy of the numba cache without the entries of `modules` (files <module>.<function>-<line>.*)."""
    tmp = Path(tempfile.mkdtemp(prefix="posedot-numba-"))
    shutil.copytree(base, tmp, dirs_exist_ok=True,
                    ignore=lambda d, names: [n for n in names if n.split(".", 1)[0] in modules])
    return tmp


def cmd_test(_args) -> int:
    pristine = json.loads((OUT / "pristine.json").read_text())
    changed = [m for m, h in pristine.items() if sha(path_of(m)) != h]
    if len(changed) != 1:
        print(f"mutate test: expected one mutated module, found {changed}", file=sys.stderr)
        return 2
    module = changed[0]
    cache = cache_without(OUT / "numba-base", importers(module))
    try:
        rc, dt = pytest(TESTS[module], cache, quiet=False)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    with open(OUT / "times.tsv", "a") as f:
        f.write(f"{module}\t{rc}\t{dt:.2f}\n")
    return rc


def load_toml(path: Path) -> dict:
    import tomllib

    return tomllib.loads(path.read_text())


def cmd_run(args) -> int:
    import toml  # cosmic-ray's own dependency, writes its config

    OUT.mkdir(parents=True, exist_ok=True)
    modules = args.modules.split(",") if args.modules else list(TESTS)
    unknown = set(modules) - set(TESTS)
    if unknown:
        sys.exit(f"unknown modules {sorted(unknown)}; known: {','.join(TESTS)}")
    (OUT / "pristine.json").write_text(json.dumps({m: sha(path_of(m)) for m in TESTS}, indent=1))
    (OUT / "times.tsv").write_text("")

    # baseline: the focused tests pass unmutated; fills the numba cache the mutants start from
    base = OUT / "numba-base"
    shutil.rmtree(base, ignore_errors=True)
    tests = list(dict.fromkeys(t for m in modules for t in TESTS[m]))
    rc, dt = pytest(tests, base)
    print(f"baseline (cold numba cache): {dt:.1f} s, exit {rc}")
    if rc:
        sys.exit("the focused tests fail on the pristine sources: fix that first")
    timing = {}
    for m in modules if args.measure else []:  # what a mutant of m costs beyond its tests: recompiling m and its importers
        _, warm = pytest(TESTS[m], base)
        cache = cache_without(base, importers(m))
        _, cold = pytest(TESTS[m], cache)
        shutil.rmtree(cache, ignore_errors=True)
        timing[m] = {"tests_s": round(warm, 1), "with_recompile_s": round(cold, 1)}
        print(f"{m}: focused tests {warm:.1f} s warm, {cold:.1f} s recompiling {','.join(sorted(importers(m)))}")
    (OUT / "timing.json").write_text(json.dumps(timing, indent=1))

    config = load_toml(CONFIG)
    config["cosmic-ray"]["module-path"] = [str(path_of(m).relative_to(ROOT)) for m in modules]
    cfg = OUT / "cosmic-ray.toml"
    cfg.write_text(toml.dumps(config))
    session = OUT / "session.sqlite"
    session.unlink(missing_ok=True)
    cr = Path(sys.executable).parent
    env = env_for(base)
    subprocess.run([cr / "cosmic-ray", "init", cfg, session], cwd=ROOT, env=env, check=True)
    subprocess.run([cr / "cr-filter-operators", session, cfg], cwd=ROOT, env=env, check=True)
    if args.sample:
        sample(session, args.sample, args.seed)
    t0 = time.perf_counter()
    subprocess.run([cr / "cosmic-ray", "exec", cfg, session], cwd=ROOT, env=env, check=True)
    wall = time.perf_counter() - t0
    changed = [m for m in TESTS if sha(path_of(m)) != json.loads((OUT / "pristine.json").read_text())[m]]
    if changed:
        sys.exit(f"sources left mutated: {changed}")
    return report(session, wall)


def sample(session: Path, n: int, seed: int) -> None:
    """Keep a seeded random n of each module's pending mutants; mark the rest skipped."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    with use_db(str(session), WorkDB.Mode.open) as db:
        by_module = {}
        for item in db.pending_work_items:
            by_module.setdefault(str(item.mutations[0].module_path), []).append(item.job_id)
        rng = random.Random(seed)
        for module, jobs in sorted(by_module.items()):
            jobs.sort()
            keep = set(rng.sample(jobs, min(n, len(jobs))))
            print(f"{module}: {len(keep)} of {len(jobs)} mutants sampled")
            db.set_multiple_results([j for j in jobs if j not in keep],
                                    WorkResult(output="not sampled", worker_outcome=WorkerOutcome.SKIPPED))


def report(session: Path, wall: float | None = None) -> int:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome

    rows = {}
    survivors = []
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item, result in db.completed_work_items:
            mut = item.mutations[0]
            module = Path(mut.module_path).name
            r = rows.setdefault(module, dict(total=0, killed=0, survived=0, timeout=0, incompetent=0, skipped=0))
            if result.worker_outcome == WorkerOutcome.SKIPPED:
                r["skipped"] += 1
                continue
            r["total"] += 1
            if result.test_outcome == TestOutcome.SURVIVED:
                r["survived"] += 1
                change = [ln for ln in (result.diff or "").splitlines() if ln[:1] in "+-" and ln[:3] not in ("+++", "---")]
                survivors.append((mut.module_path, mut.start_pos[0], mut.operator_name.removeprefix("core/"), " | ".join(change)))
            elif result.test_outcome == TestOutcome.KILLED and result.output == "timeout":
                r["timeout"] += 1
            elif result.test_outcome == TestOutcome.KILLED:
                r["killed"] += 1
            else:
                r["incompetent"] += 1
    lines = [f"{'module':16} {'run':>5} {'killed':>7} {'survived':>9} {'timeout':>8} {'incomp.':>8} {'skipped':>8}  score"]
    tot = dict(total=0, killed=0, survived=0, timeout=0, incompetent=0, skipped=0)
    for module, r in sorted(rows.items()):
        for k in tot:
            tot[k] += r[k]
        score = (r["killed"] + r["timeout"]) / r["total"] if r["total"] else float("nan")
        lines.append(f"{module:16} {r['total']:5} {r['killed']:7} {r['survived']:9} {r['timeout']:8} {r['incompetent']:8} {r['skipped']:8}  {score:.1%}")
    score = (tot["killed"] + tot["timeout"]) / tot["total"] if tot["total"] else float("nan")
    lines.append(f"{'all':16} {tot['total']:5} {tot['killed']:7} {tot['survived']:9} {tot['timeout']:8} {tot['incompetent']:8} {tot['skipped']:8}  {score:.1%}")
    times = [float(x.split("\t")[2]) for x in (OUT / "times.tsv").read_text().splitlines() if x] if (OUT / "times.tsv").exists() else []
    if wall is not None:
        lines.append(f"wall {wall / 60:.1f} min for {tot['total']} mutants" + (f", {wall / max(tot['total'], 1):.1f} s a mutant" if tot["total"] else ""))
    if times:
        lines.append(f"test command per mutant: mean {sum(times) / len(times):.1f} s, max {max(times):.1f} s")
    lines.append("survivors:")
    lines += [f"  {path}:{line}  {op}  {change}" for path, line, op, change in sorted(survivors)]
    text = "\n".join(lines)
    print(text)
    (OUT / "report.txt").write_text(text + "\n")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run")
    run.add_argument("--modules", default="", help=f"comma-separated, default all: {','.join(TESTS)}")
    run.add_argument("--sample", type=int, default=0, help="mutants per module, seeded random (0: all)")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--measure", action="store_true", help="first time each module's tests warm and with its recompile")
    sub.add_parser("test")
    sub.add_parser("report")
    args = ap.parse_args()
    if args.cmd == "test":
        return cmd_test(args)
    if args.cmd == "report":
        return report(OUT / "session.sqlite")
    return cmd_run(args)


if __name__ == "__main__":
    sys.exit(main())
