import sys

from pwmp.cli import main

sys.exit(main())
