"""`python -m jcbf.rollout` (see :mod:`jcbf.cli.rollout`)."""

import sys

from jcbf.cli.rollout import main

sys.exit(main())
