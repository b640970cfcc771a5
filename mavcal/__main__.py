"""`python -m mavcal` is the `mavcal` command."""

import sys

from mavcal.cli import main

sys.exit(main())
