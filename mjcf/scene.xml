<!-- The study's world: physics options, floor and light, the docking station and one marXbot.
     Objects live in their own files and are included here, so adding one (an obstacle, a
     second robot) needs no edit to the robot's or the station's file. -->
<mujoco model="marxbot_scene">
  <compiler angle="radian" autolimits="true"/>
  <!-- Timestep, integrator and solver chosen by the motion tests and speed: README.md. -->
  <option timestep="0.01" integrator="implicitfast" cone="pyramidal" solver="Newton"
          iterations="10" ls_iterations="10">
    <flag warmstart="enable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.92 0.92 0.92" rgb2="0.82 0.82 0.82"
             width="512" height="512"/>
    <material name="floor" texture="grid" texrepeat="16 16"/>
  </asset>

  <worldbody>
    <!-- contype 1 / conaffinity 1: the floor meets wheels and casters only -->
    <geom name="floor" type="plane" size="4 4 0.05" material="floor" contype="1" conaffinity="1"
          friction="1.0 0.005 0.0001"/>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
  </worldbody>

  <include file="docking_station.xml"/>
  <include file="marxbot.xml"/>

  <sensor>
    <!-- 1 while the chassis touches the station, from the contacts of the last substep -->
    <contact name="station_contact" body1="marxbot" body2="docking_station" data="found"/>
  </sensor>
</mujoco>
