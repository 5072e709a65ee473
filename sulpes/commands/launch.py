"""The ``sulpes`` command's entry point.

Before it imports the package's heavy parts (numpy, numba, Pinocchio and the commands: about a
second), ``sulpes run`` and ``sulpes reproduce`` on a cold numba cache start the second-core
helper (:mod:`sulpes.commands.prewarm`), so that the kernels every run shares compile from the
first moment; then :func:`sulpes.commands.cli.main` parses the arguments and runs the command, and
the helper is ended with it (Ctrl-C too).  Every other command, and ``--help``, goes straight to
the CLI.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``sulpes`` command with ``argv`` (default: the process's); returns its exit
    status."""
    args = list(sys.argv[1:] if argv is None else argv)
    helper = None
    if args[:1] in (["run"], ["reproduce"]) and not any(
            a == "-h" or (len(a) >= 3 and "--help".startswith(a))
            for a in args):  # argparse takes a prefix such as --h or --hel for --help
        from sulpes.commands import prewarm

        helper = prewarm.start(args[0])
    try:
        try:
            from sulpes.commands.cli import main as cli_main
        except KeyboardInterrupt:  # before the command's own handler is in place
            print("\nsulpes: interrupted", file=sys.stderr)
            return 130  # sulpes.commands.common.EXIT_INTERRUPTED
        return cli_main(args)
    finally:
        if helper is not None:
            prewarm.stop(helper)


if __name__ == "__main__":
    raise SystemExit(main())
