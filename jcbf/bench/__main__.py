"""`python -m jcbf.bench`."""

import sys

from jcbf.bench import main

sys.exit(main())
