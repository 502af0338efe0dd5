"""``python -m deepcq.reproduce``: the command of :mod:`deepcq.studies.reproduce`."""

import sys

from deepcq.studies.reproduce import main

if __name__ == "__main__":
    sys.exit(main())
