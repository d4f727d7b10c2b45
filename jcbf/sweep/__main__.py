"""`python -m jcbf.sweep` (see :mod:`jcbf.cli.sweep`)."""

import sys

from jcbf.cli.sweep import main

sys.exit(main())
