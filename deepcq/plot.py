"""``python -m deepcq.plot``: the command of :mod:`deepcq.viewers.plot`."""

import sys

from deepcq.viewers.plot import main

if __name__ == "__main__":
    sys.exit(main())
