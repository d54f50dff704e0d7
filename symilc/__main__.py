"""``python -m symilc``: the same as the ``symilc`` command."""

import sys

from symilc.cli import main

if __name__ == "__main__":
    sys.exit(main())
