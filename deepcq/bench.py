"""``python -m deepcq.bench``: the command of :mod:`deepcq.studies.bench`."""

from deepcq.studies.bench import main

if __name__ == "__main__":
    main()
