"""``python -m deepcq.deep_baselines``: the command of :mod:`deepcq.studies.deep_baselines`."""

import sys

from deepcq.studies.deep_baselines import main

if __name__ == "__main__":
    sys.exit(main())
