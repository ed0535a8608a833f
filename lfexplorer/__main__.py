"""``python -m lfexplorer`` and the ``lfexplorer`` console script (see :mod:`lfexplorer.cli`)."""

import sys

from .cli import EXIT_BAD_INPUT, EXIT_OK, EXIT_UNBOUNDED, main

__all__ = ["EXIT_BAD_INPUT", "EXIT_OK", "EXIT_UNBOUNDED", "main"]

if __name__ == "__main__":
    sys.exit(main())
