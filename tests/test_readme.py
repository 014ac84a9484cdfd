"""The README's example runs and says what it claims; its two fresh-machine commands are where CI reads them."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _between(marker: str) -> str:
    m = re.search(rf"<!-- {marker} -->\n```[a-z]*\n(.*?)```\n<!-- /{marker} -->", README, re.S)
    assert m, f"README.md has no block between <!-- {marker} --> markers"
    return m.group(1)


def test_fresh_machine_commands_are_marked():
    main_cmd = _between("main-command")
    assert "svfdi replay recordings/" in main_cmd and "--signature recordings/" in main_cmd
    for path in re.findall(r"recordings/\S+", main_cmd):
        assert (ROOT / path).exists(), path
    assert "pytest" in _between("test-command")


def test_python_example_detects_and_isolates(tmp_path):
    script = tmp_path / "example.py"
    script.write_text(_between("readme-example"))
    # about a minute of CPU; the limit only keeps a hung run from hanging the suite on a loaded machine
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path,
                          timeout=1800, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    alarms = [ln for ln in lines if ln.startswith("alarm at")]
    assert alarms and " k3 " in alarms[0] and alarms[0].endswith(" at raise"), proc.stdout  # the injected fault
    assert lines[-1] == "(392, 6)"
    # the README shows exactly what the example prints, each drift labelled
    assert proc.stdout == _between("readme-example-output")


def test_main_command_output_is_what_replay_prints():
    from svfdi_stream.commands.replay import format_summary, no_ranking_reason
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.replay import replay_file

    cmd = _between("main-command")
    rec, sig = re.search(r"svfdi replay (\S+) --signature (\S+)", cmd).groups()
    signature = Signature.load(ROOT / sig)
    summary = replay_file(str(ROOT / rec), signature).summary
    summary["recording"] = rec
    assert format_summary(summary, no_ranking=no_ranking_reason(signature)) + "\n" == _between("main-output")
