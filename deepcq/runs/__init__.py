"""A training run's lifecycle: its configuration's schema and checks (:mod:`.schema`, :mod:`.cli`,
:mod:`.help`), its directory (:mod:`.rundir`, :mod:`.resolvers`), the run itself (:mod:`.run`, what it
says as it goes: :mod:`.phases`, how it and a sweep end: :mod:`.sweep`) and its loggers
(:mod:`.loggers`).  The building blocks it drives (the backends, prelearning, :mod:`deepcq.io`'s atomic
writes, :mod:`deepcq.checkpoint`'s mid-trial state) never import it."""
