"""`python -m jcbf.plot` (:mod:`jcbf.cli.plot`)."""

import sys

from jcbf.cli.plot import main

sys.exit(main())
