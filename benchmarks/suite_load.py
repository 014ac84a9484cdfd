"""The whole test suite, two copies at once: does it pass, and how long does it take, on a loaded machine?

    python benchmarks/suite_load.py --rounds 5           # 5 rounds of two parallel full runs, each -n 2
    python benchmarks/suite_load.py --rounds 1 --copies 1

Each copy is an independent export of the checkout's HEAD (``git archive``) in its own temporary folder, run
with its own base temp folder, no pytest cache and its own Numba cache, so the two runs share nothing but the
machine: the case of two CI jobs (or two developers) on one 2-core machine. Each round starts both copies
together and waits for both; a round passes when both exit 0. Per run the wall time, the exit code and
pytest's last line are kept, with the machine's load average before and after; results go to
``benchmarks/results/suite_load.{json,md}``.

The suite is written not to depend on timing (tests/test_fleet.py waits on readiness, not on start-up
time), so what this measures is whether that holds under load, and the time the README states.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PYTEST = ["-m", "pytest", "-q", "-p", "no:cacheprovider"]
#: The README's test command runs pytest on this many processes (pytest-xdist ``-n``).
README_WORKERS = 2


def export(dest: Path) -> None:
    """HEAD of this checkout into ``dest`` (committed files only, as CI sees them)."""
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", "HEAD"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)


def start(copy: Path, log: Path, timeout_s: float, tests: list[str], workers: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(copy), "OPENBLAS_NUM_THREADS": "1",
           "NUMBA_CACHE_DIR": str(copy / ".numba-cache")}
    cmd = ["timeout", str(int(timeout_s)), sys.executable, *PYTEST, f"--basetemp={copy / '.pytest-tmp'}",
           *(["-n", str(workers)] if workers > 1 else []), *tests]
    return subprocess.Popen(cmd, cwd=copy, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)


def last_line(log: Path) -> str:
    lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    return lines[-1].strip("= ") if lines else ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--copies", type=int, default=2, help="suites run at once (default 2)")
    parser.add_argument("--workers", type=int, default=README_WORKERS,
                        help=f"pytest processes per copy, as the README's command (default {README_WORKERS})")
    parser.add_argument("--timeout", type=float, default=1800, help="seconds per run before it is killed")
    parser.add_argument("-o", "--output", type=Path, default=RESULTS, help="results folder")
    parser.add_argument("--keep-logs", type=Path, default=None, help="copy each run's log into this folder")
    parser.add_argument("tests", nargs="*", help="test files to run instead of the whole suite (a smoke run)")
    args = parser.parse_args(argv)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], check=True,
                            capture_output=True, text=True).stdout.strip()
    rounds = []
    for r in range(args.rounds):
        with tempfile.TemporaryDirectory(prefix="svfdi-suite-") as tmp:
            copies = [Path(tmp) / f"copy{i}" for i in range(args.copies)]
            for c in copies:
                export(c)
            load_before = os.getloadavg()[0]
            t0 = time.monotonic()
            procs = [start(c, Path(tmp) / f"copy{i}.log", args.timeout, args.tests, args.workers)
                     for i, c in enumerate(copies)]
            ended: dict[int, float] = {}
            while len(ended) < len(procs):  # each run's own end time, whichever finishes first
                for i, p in enumerate(procs):
                    if i not in ended and p.poll() is not None:
                        ended[i] = time.monotonic() - t0
                time.sleep(0.5)
            runs = []
            for i, p in enumerate(procs):
                log = Path(tmp) / f"copy{i}.log"
                runs.append({"copy": i, "exit": p.returncode, "wall_s": round(ended[i], 1), "result": last_line(log)})
                if args.keep_logs is not None:
                    args.keep_logs.mkdir(parents=True, exist_ok=True)
                    shutil.copy(log, args.keep_logs / f"round{r + 1}-copy{i}.log")
            entry = {"round": r + 1, "load_before": round(load_before, 2), "load_after": round(os.getloadavg()[0], 2),
                     "passed": all(x["exit"] == 0 for x in runs), "runs": runs}
            rounds.append(entry)
            print(f"round {r + 1}: " + "; ".join(f"copy {x['copy']} exit {x['exit']} in {x['wall_s']:.0f} s "
                                                   f"({x['result']})" for x in runs), flush=True)
            passed = report(rounds, args, commit)  # after every round: a run cut short keeps what it measured
    return 0 if passed == args.rounds else 1


def report(rounds: list[dict], args: argparse.Namespace, commit: str) -> int:
    """Write the results of the rounds so far; the number of rounds that passed."""
    from svfdi_stream.engine.bench import machine_info, write_results

    walls = [x["wall_s"] for e in rounds for x in e["runs"]]
    result = {"commit": commit, "copies": args.copies, "workers": args.workers, "rounds_asked": args.rounds, "rounds": rounds,
              "machine": machine_info(),
              "passed_rounds": sum(e["passed"] for e in rounds), "max_wall_s": max(walls), "min_wall_s": min(walls)}
    lines = [f"# The test suite, {args.copies} copies at once", "",
             f"`python benchmarks/suite_load.py --rounds {args.rounds} --copies {args.copies} --workers {args.workers}` "
             f"at commit {commit}, each copy `pytest -n {args.workers}` as the README's command "
             f"({len(rounds)} of {args.rounds} rounds run): "
             f"{result['passed_rounds']} of {len(rounds)} rounds passed (both copies exit 0); wall time per run "
             f"{min(walls):.0f}-{max(walls):.0f} s on {result['machine']['cores']} cores shared with other work.", "",
             "| round | load before | load after | copy | exit | wall s | pytest |",
             "|---:|---:|---:|---:|---:|---:|---|"]
    for e in rounds:
        for x in e["runs"]:
            lines.append(f"| {e['round']} | {e['load_before']} | {e['load_after']} | {x['copy']} | {x['exit']} | "
                         f"{x['wall_s']:.0f} | {x['result']} |")
    write_results(args.output / "suite_load", result, "\n".join(lines) + "\n")
    return result["passed_rounds"]


if __name__ == "__main__":
    sys.exit(main())
