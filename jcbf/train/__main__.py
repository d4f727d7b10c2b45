"""`python -m jcbf.train`."""

import sys

from jcbf.train import main

sys.exit(main())
