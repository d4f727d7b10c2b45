"""`python -m jcbf.train` (see :mod:`jcbf.cli.train`)."""

import sys

from jcbf.cli.train import main

sys.exit(main())
