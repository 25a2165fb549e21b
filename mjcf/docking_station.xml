<!-- The horseshoe docking station: three static boxes, 0.40 m tall, opening facing +x.
     Station frame = world frame. Dimensions and colours: README.md. -->
<mujoco model="docking_station">
  <asset>
    <!-- Polychrome colours are the default; the monochrome variant points every part at
         station_mono (marxbot_mj/model.py). -->
    <material name="station_red" rgba="0.839 0.153 0.157 1"/>
    <material name="station_green" rgba="0.173 0.627 0.173 1"/>
    <material name="station_yellow" rgba="1.0 0.895 0.201 1"/>
    <material name="station_mono" rgba="0 0.5 0.5 1"/>
  </asset>

  <default>
    <default class="station">
      <!-- margin with an equal gap: contacts within 2 mm are detected (so the contact sensor does
           not flicker while the robot is pressed against a wall) but push only on touch -->
      <geom type="box" contype="2" conaffinity="2" friction="0.2 0.005 0.0001" margin="0.002"
            gap="0.002"/>
    </default>
  </default>

  <worldbody>
    <body name="docking_station" childclass="station">
      <geom name="station_arm_left" size="0.20 0.05 0.20" pos="0.03 0.15 0.20" material="station_red"/>
      <geom name="station_arm_right" size="0.20 0.05 0.20" pos="0.03 -0.15 0.20" material="station_green"/>
      <geom name="station_back" size="0.05 0.10 0.20" pos="-0.12 0 0.20" material="station_yellow"/>
    </body>
  </worldbody>
</mujoco>
