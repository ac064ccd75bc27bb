"""`python -m safeacc`: the `safeacc` command."""

import sys

from safeacc.cli import main

sys.exit(main())
