"""Mutation check of the geometry, validation, store-writer and scale/metric modules (mutmut 3).

Not part of CI (it takes hours for all seven modules on two cores).  Run it from the repository
root with the ``mutation`` extra installed (``pip install -e '.[dev,mutation]'``):

    python bench/run_mutation.py                      # all seven modules, 30 min budget
    python bench/run_mutation.py fov lidar --budget-s 1200
    python bench/run_mutation.py --list               # the modules and their test subsets

For each module it copies the tracked (and untracked, not ignored) files into
``--workdir/<module>`` — the working tree is never touched — and runs ``mutmut run`` there with
``source_paths`` = that module and only that module's fastest test files (below), so each
mutant runs the tests that reach the mutated function (mutmut's own per-function selection).
The shared settings (pytest flags, timeouts, what to copy) are ``[tool.mutmut]`` in
``pyproject.toml``.  The budget is shared by the modules in order; a module cut off by it
reports how many mutants it left unchecked.  Results: ``--workdir/summary.txt`` (counts per
module and every surviving mutant's diff), also printed.  The last recorded run and the
survivors' triage are in ``docs/testing.md``.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: module → (file to mutate, the test files that exercise it, fastest first)
MODULES: dict[str, tuple[str, list[str]]] = {
    "camera": ("dstdata/camera.py", ["tests/test_camera.py", "tests/test_geometry_edges.py"]),
    "lidar": ("dstdata/lidar.py", ["tests/test_lidar.py", "tests/test_geometry_edges.py"]),
    "fov": ("dstdata/fov.py", ["tests/test_fov.py", "tests/test_fov_bugs.py"]),
    "metrics": ("dsttrain/metrics.py", ["tests/dsttrain/test_metrics.py"]),
    "scale": (
        "dsttrain/scale/fit.py",
        ["tests/dsttrain/test_scale_fit.py", "tests/dsttrain/test_theil_sen.py"],
    ),
    # the SIGKILL tests run the writer in child processes, which import the unmutated
    # package: they cannot see a mutant, so the in-process store tests stand for them
    "writer": ("dstdata/store/writer.py", ["tests/store/test_store.py"]),
    "validate": ("dstdata/validate/store.py", ["tests/test_validate.py"]),
}

STATUSES = ("killed", "survived", "timeout", "no tests", "suspicious", "skipped",
            "not checked", "segfault", "caught by type check")


def _copy_tree(dst: Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=ROOT, capture_output=True, check=True,
    ).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file() and not rel.startswith("mutants/"):
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def _configure(dst: Path, source: str, tests: list[str]) -> None:
    """Add the module's ``source_paths`` and test selection to the copy's [tool.mutmut]."""
    path = dst / "pyproject.toml"
    text = path.read_text()
    if "[tool.mutmut]" not in text:
        sys.exit("pyproject.toml has no [tool.mutmut] section")
    extra = (f"source_paths = [{source!r}]\n"
             f"pytest_add_cli_args_test_selection = {tests!r}\n").replace("'", '"')
    path.write_text(text.replace("[tool.mutmut]\n", "[tool.mutmut]\n" + extra, 1))


def _results(dst: Path) -> dict[str, str]:
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"],
                         cwd=dst, capture_output=True, text=True)
    found = {}
    for line in out.stdout.splitlines():
        m = re.match(r"\s+(\S+): (.+)$", line)
        if m:
            found[m.group(1)] = m.group(2).strip()
    return found


def _show(dst: Path, name: str) -> str:
    out = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=dst,
                         capture_output=True, text=True)
    return "\n".join(line for line in out.stdout.splitlines()
                     if line.startswith(("-", "+")) and not line.startswith(("---", "+++")))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("modules", nargs="*",
                        help=f"modules to mutate (default: all, in order {list(MODULES)})")
    parser.add_argument("--budget-s", type=float, default=1800, help="total wall-clock budget")
    parser.add_argument("--max-children", type=int, default=1, help="parallel mutant runs")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/dst-mutation"))
    parser.add_argument("--list", action="store_true", help="print the modules and exit")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.modules) - set(MODULES))
    if unknown:
        parser.error(f"unknown modules {unknown}; expected some of {list(MODULES)}")
    if args.list:
        for name, (source, tests) in MODULES.items():
            print(f"{name:9s} {source:26s} {' '.join(tests)}")
        return 0
    if shutil.which("mutmut") is None and subprocess.run(
            [sys.executable, "-c", "import mutmut"], capture_output=True).returncode:
        sys.exit("mutmut is not installed: pip install -e '.[mutation]'")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    env.pop("DST_CRASHPOINT", None)
    deadline = time.monotonic() + args.budget_s
    lines: list[str] = []
    args.workdir.mkdir(parents=True, exist_ok=True)
    for name in args.modules or list(MODULES):
        source, tests = MODULES[name]
        left = deadline - time.monotonic()
        if left < 60:
            lines.append(f"{name}: not run (budget spent)")
            continue
        dst = args.workdir / name
        _copy_tree(dst)
        _configure(dst, source, tests)
        t0 = time.monotonic()
        try:
            run = subprocess.run(
                [sys.executable, "-m", "mutmut", "run", "--max-children", str(args.max_children)],
                cwd=dst, env=env, capture_output=True, text=True, timeout=left,
            )
            cut = ""
            if run.returncode:
                cut = f" (mutmut exited {run.returncode}: {run.stderr.strip()[-300:]})"
        except subprocess.TimeoutExpired:
            cut = " (cut off by the budget)"
        took = time.monotonic() - t0
        res = _results(dst)
        counts = {s: sum(1 for v in res.values() if v == s) for s in STATUSES}
        summary = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
        lines.append(f"{name} ({source}; tests: {' '.join(tests)}): {len(res)} mutants in "
                     f"{took:.0f} s{cut}: {summary}")
        for mutant, status in sorted(res.items()):
            if status in ("survived", "no tests"):
                lines.append(f"  {status}: {mutant}")
                lines.extend("      " + d for d in _show(dst, mutant).splitlines())
        print("\n".join(lines[-1 - len(res):]), flush=True)
    text = "\n".join(lines) + "\n"
    (args.workdir / "summary.txt").write_text(text)
    print("\n" + "\n".join(line for line in lines if not line.startswith(" ")))
    print(f"full summary: {args.workdir / 'summary.txt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
