"""`python -m jcbf.evaluate` (see :mod:`jcbf.cli.evaluate`)."""

import sys

from jcbf.cli.evaluate import main

sys.exit(main())
