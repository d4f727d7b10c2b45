"""`python -m jcbf.robot serve` (see :mod:`jcbf.cli.robot`)."""

import sys

from jcbf.cli.robot import main

sys.exit(main())
