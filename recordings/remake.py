"""Remake the bundled recordings and signatures from the commands in manifest.json.

Run from anywhere: ``python recordings/remake.py [--only NAME ...] [--keep-train]``. Each command is run
with this interpreter's ``svfdi`` (``python -m svfdi_stream``) from the repository root, so the result is
what the manifest says on any machine; the simulator is seeded, so the samples come out identical.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "recordings" / "manifest.json"


def load_manifest() -> dict:
    return json.loads(MANIFEST.read_text())


def argv_of(command: str) -> list[str]:
    """The manifest's ``svfdi ...`` command as an argv for this interpreter."""
    words = shlex.split(command)
    if words[0] != "svfdi":
        raise ValueError(f"{MANIFEST}: command does not start with svfdi: {command}")
    return [sys.executable, "-m", "svfdi_stream", *words[1:]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", metavar="NAME", help="only entries whose file name contains NAME")
    ap.add_argument("--keep-train", action="store_true", help="keep recordings/train/ afterwards")
    args = ap.parse_args(argv)
    m = load_manifest()
    entries = [*m["train"], *m["recordings"], *m["signatures"]]
    if args.only:
        wanted = [e for e in entries if any(n in e["file"] for n in args.only)]
        needed = {f for e in wanted for f in e.get("learned_from", [])}
        entries = [e for e in entries if e in wanted or e["file"] in needed]
    (ROOT / "recordings" / "train").mkdir(exist_ok=True)
    for e in entries:
        print(f"$ {e['command']}", flush=True)
        subprocess.run(argv_of(e["command"]), cwd=ROOT, check=True)
    if not args.keep_train:
        shutil.rmtree(ROOT / "recordings" / "train", ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
