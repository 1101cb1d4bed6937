"""``python -m pipeline.cli ARGS``: the ``hdhair`` command without the console script."""
import sys

from .app import main

if __name__ == "__main__":  # not when a spawned worker process imports it (hdhair serve)
    sys.exit(main())
