"""``python -m pwmp``: the ``pwmp`` command."""

import sys

from pwmp.cli import main

sys.exit(main())
