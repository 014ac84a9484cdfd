"""svfdi-stream: streaming fault detection and isolation from Hankel singular values and subspaces.

The package is layered; each folder's ``__init__`` says what it holds and what it may import
(tests/test_layers.py enforces it), top to bottom:

- ``cli`` and ``commands/``: the ``svfdi`` command line, one module per command;
- ``fleet``: many recordings on a Dask cluster;
- ``replay``: a recording through the monitor into the sinks;
- ``io/``: MCAP sources (batch protobuf, ROS 2, JSON), live streams, the output writer;
- ``detect/``: features, signature, comparator, isolation and the streaming ``Monitor``;
- ``engine/``, ``models/`` and ``sinks/``, side by side: the ring buffer and the numba Hankel engine;
  plants, simulator, ERA and the paper's tables; Rerun and Foxglove outputs;
- ``results``, ``errors``, ``config``: plain data, the error hierarchy, numba options.

One streaming path serves every run (``detect/windowing`` over ``engine/``): plant samples → the
numba anti-alias decimator → one ``RingBuffer`` (mirrored, every window a contiguous view, int-ns
stamps) → the incremental Hankel in numba (the correlation Hankel of the subspace feature projected on
the nominal subspaces and slid per sample, the sliding Gram of ``WindowSVD`` for the singular values)
→ per window the feature and the data Hankel's normalised σ (``hankel_sigma``) → the tests of the
signature (``Monitor``) → the sinks (output MCAP, Rerun, Foxglove, JSON). A window that holds a NaN or
inf sample is a NaN window: the tests skip it and the stream goes on.

The heavy modules are imported lazily so that ``import svfdi_stream`` and ``svfdi --help`` stay fast.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_LAZY = {
    "WindowSVD": "svfdi_stream.engine.window_svd",
    "RingBuffer": "svfdi_stream.engine.ring",
    "Monitor": "svfdi_stream.detect.monitor",
    "Signature": "svfdi_stream.detect.signature",
    "SvfdiError": "svfdi_stream.errors",
}

if TYPE_CHECKING:  # pragma: no cover
    from svfdi_stream.engine.window_svd import WindowSVD  # noqa: F401
    from svfdi_stream.errors import SvfdiError  # noqa: F401
    from svfdi_stream.detect.monitor import Monitor  # noqa: F401
    from svfdi_stream.engine.ring import RingBuffer  # noqa: F401
    from svfdi_stream.detect.signature import Signature  # noqa: F401

# Modules reachable as attributes of the package (``svfdi_stream.era``) by their short names.
_MODULES = {"era": "models.era", "plants": "models.plants", "simulate": "models.simulate",
            "hankel": "engine.hankel"}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    if name in _MODULES:
        return import_module(f"svfdi_stream.{_MODULES[name]}")
    raise AttributeError(f"module 'svfdi_stream' has no attribute {name!r}")
