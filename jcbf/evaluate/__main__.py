"""`python -m jcbf.evaluate`."""

import sys

from jcbf.evaluate import main

sys.exit(main())
