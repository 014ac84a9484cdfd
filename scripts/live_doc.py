"""Regenerate the example output of docs/live.md from a run, so its numbers cannot go stale.

    python scripts/live_doc.py            # rewrite the block between the live-output markers
    python scripts/live_doc.py --check    # exit 1 (and show both) when the block differs from a fresh run

The run is the document's set-up without the wall clock: the same simulated recording (chain4, seed 2,
k2 -5 % at 300 s, 900 s) through ``svfdi monitor FILE --json-lines`` with the bundled signature, which is
the one ``svfdi learn train.mcap --model chain4`` gives from the document's first command (same seed and
length, see recordings/manifest.json). A finished file gives the same windows and events as following it
while it is written (tests/test_monitor_cli.py checks that), so the numbers are those of the live run.
Long lists are shortened to their first entry and numbers to 4 significant digits, as the document shows.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "live.md"
SIGNATURE = ROOT / "recordings" / "chain4.signature.json"
SIMULATE = ["simulate", "--plant", "chain4", "--duration", "900", "--seed", "2", "--fault", "k2:-5%@300s"]
ONSET_S = 300.0
BEGIN, END = "<!-- live-output -->", "<!-- /live-output -->"


def _short(value, depth=0):
    """Numbers to 4 significant digits; lists of dicts to their first entry and ``...``; nested dicts elided."""
    if isinstance(value, float):
        return float(f"{value:.4g}")
    if isinstance(value, list):
        if not value:
            return []
        return [_short(value[0], depth + 1), "..."] if depth == 0 else ["..."]
    if isinstance(value, dict):
        return {k: _short(v, depth + 1) for k, v in value.items()} if depth <= 1 else {"...": "..."}
    return value


def _dump(obj: dict) -> str:
    text = json.dumps(obj)
    return text.replace('"..."', "...").replace('{...: ...}', "{...}").replace("[...]", "[...]")


def run_example() -> str:
    """The block: a sentence on when the alarm came, and the event and summary lines of the monitor."""
    sys.path.insert(0, str(ROOT))
    from svfdi_stream.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "live.mcap"
        with contextlib.redirect_stderr(io.StringIO()):
            if main([*SIMULATE, "-o", str(rec)]) != 0:
                raise SystemExit("the simulation failed")
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            rc = main(["monitor", str(rec), "--signature", str(SIGNATURE), "--json-lines"])
        if rc != 0:
            raise SystemExit(f"the monitor exited {rc}")
    events = [json.loads(line) for line in out.getvalue().splitlines()]
    raised = next(e for e in events if e["event"] == "alarm_raised")
    summary = events[-1]
    summary["recording"] = "live.mcap"
    best = raised["isolation_at_raise"][0]["parameter"]
    alarm = {k: (_short(v) if k != "isolation" else ["..."]) for k, v in raised.items()}
    head = {k: _short(v) for k, v in summary.items() if k in ("event", "recording", "samples", "windows",
                                                             "first_alarm_s")}
    head.update({"config": {"...": "..."}, "alarms": ["..."]})
    lines = [f"with these seeds, the alarm about {raised['raised_s'] - ONSET_S:.0f} s (of recording time) after "
             f"the drop, `{best}` first, then the summary when the logger finishes its file:", "", "```",
             _dump(alarm), _dump(head), "```"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 when the document is stale")
    args = parser.parse_args(argv)
    doc = DOC.read_text()
    m = re.search(re.escape(BEGIN) + r"\n(.*?)" + re.escape(END), doc, re.S)
    if not m:
        raise SystemExit(f"{DOC}: no block between {BEGIN} and {END}")
    fresh = run_example()
    if args.check:
        if m.group(1) != fresh:
            print(f"{DOC} is stale; in the document:\n{m.group(1)}\nfrom a run:\n{fresh}", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(doc[:m.start(1)] + fresh + doc[m.end(1):])
    print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
