"""``python -m deepcq.report``: the command of :mod:`deepcq.studies.report`."""

import sys

from deepcq.studies.report import main

if __name__ == "__main__":
    sys.exit(main())
