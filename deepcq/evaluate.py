"""``python -m deepcq.evaluate``: the command of :mod:`deepcq.viewers.evaluate`."""

import sys

from deepcq.viewers.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
