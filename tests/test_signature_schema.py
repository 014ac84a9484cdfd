"""Signatures are validated on load: every damaged or hostile field is one line naming the file and the
field, exit 2, never a traceback; every signature ``learn`` writes passes."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.detect import signature_schema
from svfdi_stream.detect.signature import Signature
from svfdi_stream.errors import SignatureError

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "recordings" / "chain4.signature.json"


@pytest.fixture(scope="module")
def learned(tmp_path_factory) -> dict[str, Path]:
    """Signatures as ``learn`` writes them: sv with a labelled direction and subspace without directions
    (per-window tests, ``--test window``), subspace with modal directions and the accumulated GLR (the
    default), and the bundled subspace one with model directions."""
    d = tmp_path_factory.mktemp("sigs")
    common = ["--duration", "300", "-o"]
    assert main(["simulate", "--plant", "paper-coupled", "--excitation", "impulse", "--impulse-period", "10",
                 *common, str(d / "imp.mcap")]) == 0
    assert main(["simulate", "--plant", "paper-coupled", "--excitation", "impulse", "--impulse-period", "10",
                 "--fault", "k1:-5%@0s", "--seed", "2", *common, str(d / "impf.mcap")]) == 0
    assert main(["simulate", "--plant", "chain4", "--seed", "5", *common, str(d / "amb.mcap")]) == 0
    assert main(["learn", str(d / "imp.mcap"), "--feature", "sv", "--test", "window", "--fault-recording",
                 f"k1=-5%:{d / 'impf.mcap'}", "-o", str(d / "sv.json")]) == 0
    assert main(["learn", str(d / "amb.mcap"), "--feature", "subspace", "--test", "window",
                 "-o", str(d / "sub.json")]) == 0
    assert main(["learn", str(d / "amb.mcap"), "--surrogate-hours", "1", "-o", str(d / "modal.json")]) == 0
    return {"sv": d / "sv.json", "subspace": d / "sub.json", "modal": d / "modal.json", "bundled": BUNDLED,
            "rec": d / "imp.mcap"}


def test_every_learned_signature_passes(learned):
    for kind in ("sv", "subspace", "modal", "bundled"):
        doc = json.loads(learned[kind].read_text())
        signature_schema.validate(doc, file=str(learned[kind]))
        Signature.load(learned[kind])


def test_fields_the_schema_does_not_know_are_allowed(learned, tmp_path):
    doc = json.loads(learned["sv"].read_text())
    doc["thresholds"]["tests"]["new_test"] = {"threshold": 3.0, "tail": "a future one"}
    doc["stats"]["new_field"] = [1, 2, 3]
    path = tmp_path / "extended.json"
    path.write_text(json.dumps(doc))
    Signature.load(path)


def _set(doc, path, value):
    *head, last = path
    for k in head:
        doc = doc[k]
    if value is _DELETE:
        del doc[last]
    else:
        doc[last] = value


_DELETE = object()


def _nested(depth):
    x: list = []
    for _ in range(depth):
        x = [x]
    return x


# (case, signature, [(path, value)] or a text edit, words the error must hold)
CASES = [
    ("NaN token", "sv", [(("stats", "mean", 0), float("nan"))], ["stats.mean[0]", "NaN"]),
    ("Infinity token", "sv", [(("thresholds", "tests", "omnibus", "threshold"), float("inf"))],
     ["thresholds.tests.omnibus.threshold", "Infinity"]),
    ("number overflowing to inf", "subspace", lambda t: t.replace('"ridge": ', '"ridge": 1e999, "x": ', 1),
     ["reference.ridge", "finite"]),
    ("singular covariance", "sv", "singular", ["stats.covariance", "positive definite"]),
    ("indefinite covariance", "sv", "indefinite", ["stats.covariance", "positive definite"]),
    ("asymmetric covariance", "sv", "asymmetric", ["stats.covariance", "symmetric"]),
    ("missing mean", "sv", [(("stats", "mean"), _DELETE)], ["stats.mean", "missing"]),
    ("missing cusum", "subspace", [(("thresholds", "tests", "cusum"), _DELETE)], ["thresholds.tests.cusum", "missing"]),
    ("missing rows", "sv", [(("config", "rows"), _DELETE)], ["config.rows", "missing"]),
    ("null config", "sv", [(("config",), None)], ["config", "missing"]),
    ("scale of the wrong width", "sv", [(("reference", "scale"), [1.0, 1.0, 1.0, 1.0])],
     ["reference.scale", "shape"]),
    ("mean of the wrong width", "sv", "short mean", ["stats.covariance", "shape"]),
    ("directions of the wrong width", "bundled", "short J", ["directions.J", "shape"]),
    ("zero scale", "sv", [(("reference", "scale", 1), 0.0)], ["reference.scale", "positive"]),
    ("zero threshold", "sv", [(("thresholds", "tests", "omnibus", "threshold"), 0.0)],
     ["thresholds.tests.omnibus.threshold", "positive"]),
    ("negative GLR threshold", "sv", [(("thresholds", "tests", "glr", "threshold"), -4.0)],
     ["thresholds.tests.glr.threshold", "positive"]),
    ("zero cusum spread", "subspace", [(("thresholds", "tests", "cusum", "spread"), 0.0)],
     ["thresholds.tests.cusum.spread", "positive"]),
    ("negative cusum k", "subspace", [(("thresholds", "tests", "cusum", "k"), -1.0)], ["thresholds.tests.cusum.k"]),
    ("zero directional cusum scale", "bundled", [(("thresholds", "tests", "cusum", "scale", 3), 0.0)],
     ["thresholds.tests.cusum.scale", "positive"]),
    ("zero false-alarm rate", "sv", [(("thresholds", "false_alarms_per_hour"), 0.0)],
     ["thresholds.false_alarms_per_hour", "positive"]),
    ("deep nesting (parser)", "sv", [(("provenance", "x"), "DEEP")], ["nested deeper"]),
    ("deep nesting (document)", "sv", [(("provenance", "x"), _nested(40))], ["provenance.x", "nested deeper"]),
    ("huge integer literal", "sv", lambda t: t.replace('"rows": ', '"rows": ' + "9" * 5000 + ', "x": ', 1),
     ["config.rows", "5000 digits"]),
    ("integer of 30 digits", "sv", lambda t: t.replace('"rows": ', '"rows": ' + "1" + "0" * 29 + ', "x": ', 1),
     ["config.rows", "30 digits"]),
    ("huge rows", "sv", [(("config", "rows"), 10**9)], ["config.rows", "between"]),
    ("huge Hankel", "sv", [(("config", "rows"), 100_000), (("config", "cols"), 100_000)], ["config", "Hankel"]),
    ("rows as a string", "sv", [(("config", "rows"), "32")], ["config.rows", "integer"]),
    ("rank as a boolean", "sv", [(("config", "rank"), True)], ["config.rank", "integer"]),
    ("unknown feature", "sv", [(("config", "feature"), "magic")], ["config.feature", "one of"]),
    ("channels twice", "sv", [(("channels",), ["y1", "y1", "y2"])], ["channels", "twice"]),
    ("channels not a list", "sv", [(("channels",), "y1,y2,y3")], ["channels", "names"]),
    ("ragged covariance", "sv", "ragged", ["stats.covariance", "numeric array"]),
    ("directions without a GLR threshold", "sv", [(("thresholds", "tests", "glr"), _DELETE)],
     ["thresholds.tests.glr", "missing"]),
    ("a list, not an object", "sv", lambda t: "[" + t + "]", ["not an svfdi signature"]),
    ("zero accumulated threshold", "modal", [(("thresholds", "tests", "accumulated", "threshold"), 0.0)],
     ["thresholds.tests.accumulated.threshold", "positive"]),
    ("accumulated group beyond its basis", "modal",
     [(("thresholds", "tests", "accumulated", "test", "groups", 1), [0, 99])],
     ["thresholds.tests.accumulated.test.groups", "column"]),
    ("accumulated variances of the wrong width", "modal", "short lrv", ["thresholds.tests.accumulated.test", "shape"]),
    ("negative long-run variance", "modal", [(("thresholds", "tests", "accumulated", "test", "lrv", 0, 0), -1.0)],
     ["thresholds.tests.accumulated.test.lrv", "positive"]),
    ("modal basis without modes", "modal", [(("modal",), _DELETE)], ["thresholds.tests.accumulated.basis", "modal"]),
    ("modal frequency not positive", "modal", [(("modal", "frequency_hz", 0), -0.3)],
     ["modal.frequency_hz", "positive"]),
    ("modal directions of the wrong width", "modal", "short modal J", ["modal.J", "shape"]),
    ("modal kinds out of order", "modal", [(("modal", "kinds"), ["damping", "frequency"])],
     ["modal.kinds", "frequency, damping"]),
    ("modal kinds without their columns", "modal", [(("modal", "kinds"), ["frequency", "damping", "shape"])],
     ["modal.J", "columns, expected"]),
]


def _edit(doc: dict, how: str) -> None:
    cov = np.asarray(doc["stats"]["covariance"])
    if how == "singular":
        cov[:, 0] = cov[0, :] = 0.0
    elif how == "indefinite":
        cov[0, 0] = -1.0
    elif how == "asymmetric":
        cov[0, 1] += 1.0
    elif how == "short mean":
        doc["stats"]["mean"] = doc["stats"]["mean"][:-1]
    elif how == "short J":
        doc["directions"]["J"] = [row[:-1] for row in doc["directions"]["J"]]
    elif how == "short lrv":
        doc["thresholds"]["tests"]["accumulated"]["test"]["bias_var"].pop()
        return
    elif how == "short modal J":
        doc["modal"]["J"].pop()
        return
    elif how == "ragged":
        doc["stats"]["covariance"][1] = doc["stats"]["covariance"][1][:-1]
        return
    doc["stats"]["covariance"] = cov.tolist()


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_a_bad_signature_is_one_line_naming_file_and_field(case, learned, tmp_path, capsys):
    name, base, change, words = case
    text = learned[base].read_text()
    if callable(change):
        text = change(text)
    else:
        doc = copy.deepcopy(json.loads(text))
        if isinstance(change, str):
            _edit(doc, change)
        else:
            for path, value in change:
                _set(doc, path, value)
        text = json.dumps(doc)  # NaN and Infinity become the JSON tokens
        if "DEEP" in text:
            text = text.replace('"DEEP"', "[" * 100_000 + "]" * 100_000)
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    with pytest.raises(SignatureError) as err:
        Signature.load(bad)
    assert str(bad) in str(err.value)
    rc = main(["replay", str(learned["rec"]), "--signature", str(bad)])
    stderr = capsys.readouterr().err
    assert rc == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    for word in [str(bad), *words]:
        assert word in lines[0], lines[0]
