<!--
  Obstacle scene "window": a wall 0.04 m thick across the table 0.45 m in front of the base,
  0.6 m tall and 1.4 m wide, with a window 0.5 m wide from 0.1 m to 0.55 m above the table.
  Targets beyond the wall are reached through the window.
-->
<mujoco model="ur5_window">
  <include file="reach.xml"/>
  <asset>
    <material name="obstacle" rgba="0.6 0.62 0.7 1"/>
  </asset>
  <worldbody>
    <geom name="obstacle_wall_left" type="box" size="0.02 0.225 0.3" pos="0.45 0.475 0.3"
          material="obstacle"/>
    <geom name="obstacle_wall_right" type="box" size="0.02 0.225 0.3" pos="0.45 -0.475 0.3"
          material="obstacle"/>
    <geom name="obstacle_wall_sill" type="box" size="0.02 0.25 0.05" pos="0.45 0 0.05"
          material="obstacle"/>
    <geom name="obstacle_wall_lintel" type="box" size="0.02 0.25 0.025" pos="0.45 0 0.575"
          material="obstacle"/>
  </worldbody>
</mujoco>
