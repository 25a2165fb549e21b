"""The MJCF models (installed as marxbot_mj.mjcf): robot, docking station and scene."""
