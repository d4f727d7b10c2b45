"""`python -m jcbf.sweep`."""

import sys

from jcbf.sweep import main

sys.exit(main())
