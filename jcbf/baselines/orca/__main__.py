"""`python -m jcbf.baselines.orca` (see :mod:`jcbf.cli.orca`)."""

import sys

from jcbf.cli.orca import main

sys.exit(main())
