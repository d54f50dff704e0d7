"""``python -m symilc``: the same as the ``symilc`` command."""

import sys

from symilc.cli import main

sys.exit(main())
