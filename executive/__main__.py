"""`python -m executive`: the `executive` command."""

import sys

from executive.cli import main

sys.exit(main())
