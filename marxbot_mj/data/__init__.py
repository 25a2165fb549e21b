"""Datasets on disk: the zarr layout, crash-safe commits with block checksums, checks, pending
runs and the LeRobot / robomimic exports. Imports `world`, `expert` and `episode`."""
