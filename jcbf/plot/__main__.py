"""`python -m jcbf.plot`."""

import sys

from jcbf.plot import main

sys.exit(main())
