"""Benchmarks of tb-demo (run `python -m bench`; not collected by pytest).

Families: control step cost with its phase breakdown (`steps`), srmtp against Pink on the same LWR model
(`pink_compare`) and whole headless runs of the command line (`runs`); `report` holds the statistics, the
machine description, the targets and the table.
"""
