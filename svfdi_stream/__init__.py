"""svfdi-stream: streaming fault detection and isolation from Hankel singular values and subspaces.

The heavy modules are imported lazily so that ``import svfdi_stream`` and ``svfdi --help`` stay fast.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_LAZY = {
    "WindowSVD": "svfdi_stream.engine",
    "RingBuffer": "svfdi_stream.ring",
    "Monitor": "svfdi_stream.monitor",
    "Signature": "svfdi_stream.signature",
    "SvfdiError": "svfdi_stream.errors",
}

if TYPE_CHECKING:  # pragma: no cover
    from svfdi_stream.engine import WindowSVD  # noqa: F401
    from svfdi_stream.errors import SvfdiError  # noqa: F401
    from svfdi_stream.monitor import Monitor  # noqa: F401
    from svfdi_stream.ring import RingBuffer  # noqa: F401
    from svfdi_stream.signature import Signature  # noqa: F401

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    if name in {"era", "plants", "simulate", "hankel"}:
        return import_module(f"svfdi_stream.{name}")
    raise AttributeError(f"module 'svfdi_stream' has no attribute {name!r}")
