"""The package's layers, read from its import graph (every import, also those inside functions).

Each folder may import only the layers below it; the rules are those the folders' ``__init__``
docstrings state. A broken rule names the module and the import."""

from __future__ import annotations

import ast
import pathlib

import svfdi_stream

BASE = {"config", "errors", "results", "__version__"}
# layer -> the layers (other than itself) it may import
ALLOWED = {
    "engine": BASE,
    "models": BASE,
    "sinks": BASE,
    "detect": BASE | {"engine", "models"},
    "io": BASE,
    "replay": BASE | {"io", "detect", "engine", "models", "sinks"},
    "fleet": BASE | {"replay", "io", "detect", "engine", "models", "sinks"},
    "commands": BASE | {"fleet", "replay", "io", "detect", "engine", "models", "sinks", "cli"},
    "cli": BASE | {"commands"},
    "__main__": {"cli"},
    "__init__": BASE | {"engine", "detect", "models"},
    "config": {"errors"},
    "errors": set(),
    "results": {"errors"},
}


def layer_violations(package_root: pathlib.Path, package: str = "svfdi_stream") -> list[str]:
    """Every import of ``package`` inside ``package_root`` that its layer may not make."""
    found = []
    for path in sorted(package_root.rglob("*.py")):
        rel = path.relative_to(package_root).parts
        layer = rel[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets: list[str] = []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                if node.module == package:
                    targets = [alias.name for alias in node.names]
                elif node.module.startswith(package + "."):
                    targets = [node.module.split(".")[1]]
            elif isinstance(node, ast.ImportFrom) and node.level > 0:
                found.append(f"{path}:{node.lineno}: relative import (the package uses absolute imports)")
            elif isinstance(node, ast.Import):
                targets = [a.name.split(".")[1] for a in node.names if a.name.startswith(package + ".")]
            for target in targets:
                if target == layer:
                    continue
                if target not in ALLOWED.get(layer, set()):
                    found.append(f"{path}:{node.lineno}: {layer} imports {target}")
    return found


def test_the_package_keeps_its_layers():
    root = pathlib.Path(svfdi_stream.__file__).parent
    assert layer_violations(root) == []


def test_every_top_level_module_has_a_layer_rule():
    root = pathlib.Path(svfdi_stream.__file__).parent
    names = {p.name.removesuffix(".py") for p in root.iterdir() if p.suffix == ".py" or (p / "__init__.py").exists()}
    assert names - set(ALLOWED) == set()


def test_a_broken_rule_is_reported(tmp_path):
    pkg = tmp_path / "svfdi_stream"
    (pkg / "engine").mkdir(parents=True)
    (pkg / "detect").mkdir()
    (pkg / "engine" / "ring.py").write_text("from svfdi_stream.errors import SvfdiError\n")
    (pkg / "engine" / "bad.py").write_text("def f():\n    from svfdi_stream.io import source\n")
    (pkg / "detect" / "bad.py").write_text("import svfdi_stream.sinks.rerun\n")
    assert layer_violations(pkg) == [
        f"{pkg / 'detect' / 'bad.py'}:1: detect imports sinks",
        f"{pkg / 'engine' / 'bad.py'}:2: engine imports io",
    ]
