"""``python -m crossview``: the same command line as ``crossview``."""
import sys

from crossview.cli import main

sys.exit(main())
