"""The world: MJCF element names and the study's constants, the scene and its stations, pose
geometry, dm_control physics and the scanner. The bottom layer: it imports no other layer."""
