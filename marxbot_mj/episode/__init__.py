"""One episode: its configuration and rules, the tasks, the runs of a dataset (starts and goals),
and the dm_env environment that plays it one run at a time. Imports `world` and `expert`."""
