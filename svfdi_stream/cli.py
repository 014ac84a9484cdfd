"""The ``svfdi`` command line: ``main(argv) -> int``.

Each sub-command lives in ``svfdi_stream.commands.<name>`` with ``add_arguments(parser)`` and
``run(args) -> int``; heavy imports happen inside ``run`` so ``--help`` is instant. Errors of the package's
own hierarchy (and OS errors on files) become one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from importlib import import_module

from svfdi_stream import __version__
from svfdi_stream.errors import SvfdiError

COMMANDS: dict[str, str] = {
    "simulate": "simulate a plant (optionally with a fault) into an MCAP recording",
    "learn": "learn a nominal signature from recordings",
    "replay": "replay a recording through the monitor",
    "monitor": "monitor a live source (stdin stream or a growing recording)",
    "replay-many": "replay many recordings on a Dask cluster",
    "identify": "identify modes (ERA; NExT for ambient data)",
    "plant": "print a plant (preset or TOML file) as parsed, with its modes",
    "paper": "reproduce the paper's tables beside the printed values",
    "bench": "run the per-window latency benchmark",
}


def needs(option: str, needed: str, *, given: bool, present: bool) -> None:
    """Refuse ``option`` when it is ``given`` without ``needed`` (``present``): it would be ignored silently.

    >>> needs("--speed", "--realtime", given=True, present=True)
    """
    if given and not present:
        from svfdi_stream.errors import ConfigError

        raise ConfigError(f"{option} works only with {needed}: add {needed}, or leave {option} out", field=option)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="svfdi", description="Streaming SVFDI fault detection and isolation.")
    parser.add_argument("--version", action="version", version=f"svfdi-stream {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, help_text in COMMANDS.items():
        module = import_module(f"svfdi_stream.commands.{name.replace('-', '_')}")
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


#: BLAS thread pools the command line keeps at one thread unless the environment says otherwise: the
#: monitor's matrices are small (tens to a few hundred rows), where a multithreaded BLAS spins more than it
#: computes (a replay took 1.4x the CPU time); fleet workers inherit the setting. Set before numpy loads.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def main(argv: Sequence[str] | None = None) -> int:
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if not getattr(args, "command", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except SvfdiError as err:
        print(f"svfdi {args.command}: error: {err}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as err:
        print(f"svfdi {args.command}: error: {err.filename}: {err.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"svfdi {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
