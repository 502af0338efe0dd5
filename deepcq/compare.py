"""``python -m deepcq.compare``: the command of :mod:`deepcq.studies.compare`."""

import sys

from deepcq.studies.compare import main

if __name__ == "__main__":
    sys.exit(main())
