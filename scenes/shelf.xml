<!--
  Obstacle scene "shelf": an open-fronted shelf on the table in front of the base, facing it:
  two side panels, a back panel and a top board 0.45 m above the table. Targets inside it
  are reached under the board, between the panels.
-->
<mujoco model="ur5_shelf">
  <include file="reach.xml"/>
  <asset>
    <material name="obstacle" rgba="0.55 0.4 0.25 1"/>
  </asset>
  <worldbody>
    <geom name="obstacle_shelf_top" type="box" size="0.16 0.3 0.015" pos="0.55 0 0.465"
          material="obstacle"/>
    <geom name="obstacle_shelf_left" type="box" size="0.16 0.015 0.225" pos="0.55 0.315 0.225"
          material="obstacle"/>
    <geom name="obstacle_shelf_right" type="box" size="0.16 0.015 0.225" pos="0.55 -0.315 0.225"
          material="obstacle"/>
    <geom name="obstacle_shelf_back" type="box" size="0.015 0.33 0.24" pos="0.725 0 0.24"
          material="obstacle"/>
  </worldbody>
</mujoco>
