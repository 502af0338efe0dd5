"""``python -m deepcq.extensions``: the command of :mod:`deepcq.studies.extensions`."""

import sys

from deepcq.studies.extensions import main

if __name__ == "__main__":
    sys.exit(main())
