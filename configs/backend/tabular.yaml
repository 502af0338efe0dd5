# Tabular backend: Q-tables and sparse augmented tables, trained by numba-compiled loops. It has no
# setting of its own (memory_limit, a run setting, bounds JSQ's and JSAQ's tables).
defaults:
  - tabular_schema
name: tabular
