"""Campaigns: a parameter study as ordinary `bench run`s over a grid × seeds, run on dask.distributed.

``spec`` reads and validates a campaign file, ``engine`` runs it on a Dask cluster (resumable,
a run whose worker died is done again), ``table`` writes the results table and the summary.
"""
