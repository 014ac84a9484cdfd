"""`svfdi simulate` (not built yet)."""

from __future__ import annotations

import argparse

from svfdi_stream.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    raise ConfigError("svfdi simulate is not available yet")
