# Tabular backend: Q-tables and sparse augmented tables, trained by numba-compiled loops.
name: tabular
