"""``python -m hcviz.cli``: the ``hcviz`` command."""

import sys

from hcviz.cli import main

sys.exit(main())
