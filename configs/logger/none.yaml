# No logger: the run directory's files (episodes.csv, summary.json, trials/) are the record.
name: none
