"""``python -m pipeline.cli ARGS``: the ``hdhair`` command without the console script."""
import sys

from .app import main

sys.exit(main())
