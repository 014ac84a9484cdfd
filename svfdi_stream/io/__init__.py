"""MCAP input and output: plant-output sources, recording writers and the monitor's output recording.

- :class:`Recording` / :class:`SampleBlock` (``source``): one topic as sample blocks with integer-ns time.
- :func:`write_recording` (``writer``): plant outputs in any input encoding (used by ``svfdi simulate``).

Submodules are imported on first use so that ``import svfdi_stream.io`` stays cheap.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_LAZY = {
    "Recording": "svfdi_stream.io.source",
    "SampleBlock": "svfdi_stream.io.source",
    "write_recording": "svfdi_stream.io.writer",
    "mcap_writer": "svfdi_stream.io.writer",
    "OutputRecording": "svfdi_stream.io.output",
    "read_output": "svfdi_stream.io.output",
    "signals_to_interrupt": "svfdi_stream.io.output",
    "ENCODINGS": "svfdi_stream.io.decode",
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'svfdi_stream.io' has no attribute {name!r}")
