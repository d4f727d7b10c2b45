"""`python -m jcbf.bench` (see :mod:`jcbf.cli.bench`)."""

import sys

from jcbf.cli.bench import main

sys.exit(main())
