"""`python -m jcbf.export` (see :mod:`jcbf.cli.export`)."""

import sys

from jcbf.cli.export import main

sys.exit(main())
