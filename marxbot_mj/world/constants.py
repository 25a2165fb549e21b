"""Names of MJCF elements that Python touches, and the study's fixed numbers (SI units).

Sources: docs/PAPER.md (the paper and its original code); `mjcf/README.md` is the model card.
The station's shape is read from the MJCF by `marxbot_mj.world.stations`.
"""

import math

# --- MJCF element names (tests check that each exists in the compiled model) ---
ROBOT_BODY = "marxbot"
ROOT_JOINT = "marxbot_root"
LEFT_WHEEL_JOINT = "left_wheel"
RIGHT_WHEEL_JOINT = "right_wheel"
LEFT_MOTOR = "left_motor"
RIGHT_MOTOR = "right_motor"
CHASSIS_GEOM = "chassis"
SCANNER_SITE = "scanner"
SCAN_SITE_PREFIX = "scan_"  # sites and rangefinder sensors scan_000 ... scan_179
STATION_BODY = "docking_station"
STATION_GEOMS = ("station_arm_left", "station_arm_right", "station_back")
STATION_MONO_MATERIAL = "station_mono"
FLOOR_GEOM = "floor"
STATION_CONTACT_SENSOR = "station_contact"
TOP_CAMERA = "top"  # rendering only: top-down on the station and the 4 m square round it
FOLLOW_CAMERA = "follow"  # rendering only: tracks the robot from behind and above

# --- robot (docs/PAPER.md, "Robot") ---
ROBOT_RADIUS = 0.085  # m, Enki Marxbot body
AXLE = 0.15  # m between the drive wheels (Enki)
WHEEL_RADIUS = 0.027  # m (real marXbot)
MAX_WHEEL_SPEED = 0.30  # m/s at the rim (Enki), clamped
SCANNER_HEIGHT = 0.11  # m above the ground (Enki OmniCam)

# --- scanner: 180 rays, angle_i = -pi + i*2pi/180, index 90 straight ahead, CCW ---
SCAN_RAYS = 180
SCAN_RANGE = 1.5  # m; a miss reports exactly this
SCAN_MISS_COLOUR = (0.5, 0.5, 0.5)

# --- docking station (its boxes: marxbot_mj.world.stations, from the MJCF) ---
STATION_BOUNDING_RADIUS = 0.3048  # m (paper); the goal's distance from the station centre

# --- tasks ---
CONTROL_TIMESTEP = 0.1  # s (paper)
SUBSTEPS = 10  # physics steps of mjcf/scene.xml's 0.01 s timestep per control step (ours)
EPISODE_STEPS = 200  # control steps = 20 s (paper)
STEPS_AFTER_GOAL = 10  # the run ends 10 control steps after the goal is reached (paper)
FIXED_GOAL = (STATION_BOUNDING_RADIUS + ROBOT_RADIUS, 0.0, math.pi)  # (0.3898, 0, pi)
INITIAL_RADIUS = 1.8  # m, initial positions uniform over this disc around the goal
STATION_CLEARANCE = 0.01  # m the robot disc must keep from the station at reset (ours)
RING_GOAL_RADII = (0.5422, 1.0844)  # m, Task 2 goal positions around the station centre
GOAL_POSITION_TOLERANCE = 1e-3  # m (paper)
GOAL_HEADING_TOLERANCE = math.radians(0.5)  # rad (paper)
DOCKING_POSITION_TOLERANCE = 0.02  # m: a practical docking tolerance (ours)
DOCKING_HEADING_TOLERANCE = math.radians(5.0)  # rad (ours)
FLOOR_HALF_SIZE = 4.0  # m; poses must lie on the floor

# --- "near the goal": four radii of four different things, each named for what it bounds (ours) ---
# (The expert's near-goal law has its own entry and exit radii: `expert.near_goal.NearGoalConfig`
# radius_in / radius_out, inside NEAR_GOAL_RELABEL_RADIUS, which a test checks.)
NEAR_GOAL_START_RADIUS = 0.06  # m: 'near-goal' starts lie within it (where learners miss)
NEAR_GOAL_START_HEADING = math.radians(30)  # rad: ... their heading within it of the goal's
NEAR_GOAL_WEIGHT_RADIUS = 0.10  # m: training's --near-goal-weight weighs the states within it
NEAR_GOAL_RELABEL_RADIUS = 0.15  # m: a control head's refit takes an expert's labels within it
