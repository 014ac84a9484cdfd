"""The README's example runs and says what it claims; its two fresh-machine commands are where CI reads them."""

from __future__ import annotations

import os
import re
import shutil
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
    # about a minute of CPU; the limit only keeps a hung run from hanging the suite on a loaded machine. The
    # tree under test comes first, as for every other test: an installed copy has a numba cache of its own,
    # which a fresh clone's run would fill again for this one test (test_the_installed_package_is_whole
    # checks the installed copy)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path,
                          timeout=1800, check=False, env=env)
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


_INSTALLED = """
import importlib, importlib.resources, pkgutil
import svfdi_stream
names = [m.name for m in pkgutil.walk_packages(svfdi_stream.__path__, "svfdi_stream.")
         if not m.name.endswith("__main__")]
for name in names:
    importlib.import_module(name)
io = importlib.resources.files("svfdi_stream.io")
assert all(io.joinpath(f).is_file() for f in ("sample_batch.proto", "outputs.proto"))
print(svfdi_stream.__file__, len(names))
"""


def test_the_installed_package_is_whole(tmp_path):
    """Whatever Python runs the suite imports, from outside the tree, every module of the package and its
    package data (the .proto schemas), and its `svfdi` command answers: what a `pip install .` must hold."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-c", _INSTALLED], capture_output=True, text=True, cwd=tmp_path,
                          env=env, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    where, count = proc.stdout.split()
    assert int(count) >= 40, proc.stdout
    svfdi = shutil.which("svfdi", path=str(Path(sys.executable).parent))
    if where.startswith(str(ROOT)):  # an editable install: the command is the tree's
        assert svfdi is None or subprocess.run([svfdi, "--help"], capture_output=True, env=env).returncode == 0
        return
    assert svfdi is not None, "the installed package has no svfdi command beside its Python"
    out = subprocess.run([svfdi, "--help"], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)
    assert out.returncode == 0 and "replay" in out.stdout, out.stderr
