"""Hostile MCAP files stay bounded: each file of the corpus (tests/hostile_mcap.py) is read in bounded
memory and time and gives a one-line error naming the byte offset, never a traceback.

In process, :func:`read_items` is checked for each file (what it yields); through the CLI in a
subprocess, ``replay`` and ``monitor -`` on each file with the child's peak RSS and CPU time from
``wait4`` (bounds: 400 MB and 10 s of CPU, generous for files of at most a few MB; wall time only guards
against a hang, the machine is shared)."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import hostile_mcap as hostile
import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.io import mcapfile
from svfdi_stream.io.writer import write_recording

ROOT = Path(__file__).resolve().parents[1]
MAX_RSS_MB = 400
MAX_CPU_S = 10.0

# what the error must say, per file (the chunk cases name the byte offset of the chunk)
EXPECT = {
    "zstd-bomb-4GiB": "byte 339",
    "zstd-bomb-declared-1MB": "byte 339",
    "lz4-bomb-1GiB": "byte 339",
    "declared-64GiB": "byte 339",
    "declared-2^63": "byte 339",
    "declared-2^64-1": "byte 339",
    "truncated-bomb": "byte 339",
    "zero-chunk": "byte 339",
    "message-storm": "not JSON",
    "schema-storm": "byte 339",
    "channels-65536": "65536 topics",
    "nested-json": "nested too deeply",
    "nested-schema": None,  # a schema nested 200 000 levels: never parsed, the messages replay
}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> dict[str, Path]:
    return hostile.write_corpus(tmp_path_factory.mktemp("hostile"))


@pytest.fixture(scope="module")
def sig(tmp_path_factory) -> Path:
    """A signature for the corpus' two JSON channels a, b at 100 Hz."""
    d = tmp_path_factory.mktemp("sig")
    rng = np.random.default_rng(160)
    write_recording(d / "ab.mcap", np.arange(6000, dtype=np.int64) * 10_000_000, rng.standard_normal((6000, 2)),
                    ["a", "b"], encoding="json")
    path = d / "ab.json"
    assert main(["learn", str(d / "ab.mcap"), "--feature", "sv", "--rows", "4", "--cols", "40", "--rank", "2",
                 "--hop", "20", "-o", str(path)]) == 0
    return path


def test_the_corpus_is_small(corpus):
    assert set(corpus) == set(EXPECT)
    assert max(p.stat().st_size for p in corpus.values()) < 5 << 20


@pytest.mark.parametrize("name", list(EXPECT))
def test_read_items_reports_damage_with_its_offset(corpus, name):
    items = list(mcapfile.read_items(io.BytesIO(corpus[name].read_bytes())))
    damage = [i for i in items if isinstance(i, mcapfile.Damage)]
    if name in ("message-storm", "channels-65536", "nested-json", "nested-schema"):
        assert not damage  # well-framed records: what they hold is the decoder's business
        return
    assert damage and damage[0].offset == 339, damage
    assert "\n" not in damage[0].message and str(damage[0].offset) in damage[0].message
    good = [i for i in items if isinstance(i, mcapfile.Messages)]
    assert sum(len(m) for m in good) == 3  # the valid chunk before the hostile one is kept


def test_the_chunk_limit_is_configurable(corpus, monkeypatch):
    data = corpus["zero-chunk"].read_bytes()  # 30 MiB of zeros: under the default limit, framed and refused
    first = [i for i in mcapfile.read_items(io.BytesIO(data)) if isinstance(i, mcapfile.Damage)][0]
    assert "opcode 0x00" in first.message
    monkeypatch.setenv("SVFDI_MAX_CHUNK_MB", "8")
    first = [i for i in mcapfile.read_items(io.BytesIO(data)) if isinstance(i, mcapfile.Damage)][0]
    assert "more than the limit of 8 MiB" in first.message


# One warmed-up child per command (imports and compiled kernels loaded once), which forks a grandchild
# per file: each file is one ``svfdi`` CLI run in its own process, measured by wait4 (its peak RSS
# includes the ~150 MB of the loaded package it was forked from).
_DRIVER = r"""
import json, os, sys, tempfile, time
from svfdi_stream.cli import main
import svfdi_stream.commands.replay, svfdi_stream.commands.monitor, svfdi_stream.io.source
import svfdi_stream.replay, svfdi_stream.io.live, svfdi_stream.io.output, svfdi_stream.sinks.rerun
import svfdi_stream.sinks.foxglove, svfdi_stream.detect.monitor
from svfdi_stream.detect.signature import Signature
from svfdi_stream.detect.monitor import Monitor
from svfdi_stream.io import records
records.walk(b"", 1)
Monitor(Signature.load(sys.argv[2]))  # compiled kernels loaded before the forks
for argv, stdin in json.loads(sys.argv[1]):
    err = tempfile.TemporaryFile()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:
        os.dup2(err.fileno(), 2)
        os.dup2(os.open(stdin or os.devnull, os.O_RDONLY), 0)
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
        sys.stdin = open(0, "r", closefd=False)
        os._exit(main(argv))
    _, status, usage = os.wait4(pid, 0)
    err.seek(0)
    print(json.dumps({"rc": os.waitstatus_to_exitcode(status), "rss_mb": usage.ru_maxrss / 1024,
                      "cpu_s": usage.ru_utime + usage.ru_stime, "wall_s": time.monotonic() - t0,
                      "stderr": err.read().decode(errors="replace")}), flush=True)
"""


@pytest.fixture(scope="module")
def runs(corpus, sig) -> dict[tuple[str, str], dict]:
    jobs = [(["replay", str(corpus[n]), "--signature", str(sig)], None) if c == "replay"
            else (["monitor", "-", "--signature", str(sig)], str(corpus[n])) for c, n in RUNS]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    env.pop("SVFDI_MAX_CHUNK_MB", None)
    proc = subprocess.run([sys.executable, "-c", _DRIVER, json.dumps(jobs), str(sig)], env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(results) == len(RUNS)
    for run, r in zip(RUNS, results, strict=True):
        print(f"{run[0]:8s} {run[1]:24s} rc {r['rc']} {r['rss_mb']:6.0f} MB {r['cpu_s']:5.2f} s CPU "
              f"{r['wall_s']:5.2f} s")
    return dict(zip(RUNS, results, strict=True))


STREAMED = ["zstd-bomb-4GiB", "lz4-bomb-1GiB", "declared-2^63", "truncated-bomb", "message-storm"]
RUNS = [("replay", n) for n in EXPECT] + [("monitor", n) for n in STREAMED]


@pytest.mark.slow
@pytest.mark.parametrize("command,name", RUNS, ids=[f"{c}-{n}" for c, n in RUNS])
def test_cli_on_a_hostile_file_is_bounded(runs, command, name):
    r = runs[(command, name)]
    err = r["stderr"]
    assert "Traceback" not in err, err[-2000:]
    lines = [ln for ln in err.strip().splitlines() if "error" in ln]
    if EXPECT[name] is None:  # readable enough: replayed
        assert r["rc"] == 0 and not lines, err[-2000:]
    else:
        assert r["rc"] == 2 and len(lines) == 1, err[-2000:]
        # a stream cut inside the chunk is reported where it ends (the live reader waits for no more)
        expect = "byte" if (command, name) == ("monitor", "truncated-bomb") else EXPECT[name]
        assert expect in lines[0] and len(lines[0]) < 1000, lines[0]
    assert r["rss_mb"] < MAX_RSS_MB, f"peak RSS {r['rss_mb']:.0f} MB"
    assert r["cpu_s"] < MAX_CPU_S, f"CPU {r['cpu_s']:.1f} s"
    assert r["wall_s"] < 120
