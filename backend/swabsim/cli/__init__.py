"""The ``swabsim`` command. Each command group lives in its own module with a ``register(sub)``.

Conventions: ``--json`` prints one JSON document on stdout; bad input exits 2 with one line on
stderr that names the field and the limit; progress bars (tqdm) go to stderr.

Every call builds the whole parser (every group module and the job-kind table), so the group modules
import the engine (``swabsim.physics``, ``swabsim.anatomy``: numba), the service, httpx and distributed
inside the commands that use them: ``swabsim --help`` and a bad flag answer in about a second
(``tests/test_imports.py``).
"""

from __future__ import annotations

import argparse
import logging
import sys

from pydantic import ValidationError

from . import anatomy, bench, physics, population, service, studies
from ._common import CLIError, format_validation_error

__all__ = ["main"]

# command-group modules, in help order; each defines register(subparsers)
_GROUPS = (physics, anatomy, studies, population, service, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swabsim", description=__doc__.splitlines()[0])
    parser.add_argument("--log-level", default="WARNING", help="logging level (default WARNING)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in _GROUPS:
        module.register(sub)
    studies.register_remaining(sub)  # a command for every other study kind of the job-kind table
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        rc = args.func(args)
    except CLIError as exc:
        print(f"swabsim {args.command}: {exc}", file=sys.stderr)
        return 2
    except ValidationError as exc:
        print(f"swabsim {args.command}: {format_validation_error(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:
        if isinstance(exc, (ValueError, KeyError, NotImplementedError)) and getattr(
            args, "_user_error_ok", True
        ):  # NotImplementedError: e.g. a tissue law this engine does not have (its message names the field)
            print(f"swabsim {args.command}: {exc}", file=sys.stderr)
            return 2
        raise
    return int(rc or 0)
