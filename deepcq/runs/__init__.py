"""A training run's lifecycle: its configuration's schema and checks (:mod:`.schema`, :mod:`.cli`), its
directory (:mod:`.rundir`, :mod:`.resolvers`), the run itself (:mod:`.run`), its atomic writes
(:mod:`.io`) and its loggers (:mod:`.loggers`)."""
