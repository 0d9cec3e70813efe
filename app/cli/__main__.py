"""``python -m app.cli``: the `pic` console script."""
import sys

from . import main

sys.exit(main())
