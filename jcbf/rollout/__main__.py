"""`python -m jcbf.rollout`."""

import sys

from jcbf.rollout import main

sys.exit(main())
