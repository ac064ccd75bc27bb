"""`python -m safeacc.cli`: the `safeacc` command."""

import sys

from safeacc.cli import main

sys.exit(main())
