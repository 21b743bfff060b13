<!--
  Obstacle scene "pillar": the reach task with a square pillar, 0.7 m tall, standing on the
  table 0.45 m in front of the base. Targets behind it make the arm swing around or over it.
-->
<mujoco model="ur5_pillar">
  <include file="reach.xml"/>
  <asset>
    <material name="obstacle" rgba="0.85 0.55 0.25 1"/>
  </asset>
  <worldbody>
    <geom name="obstacle_pillar" type="box" size="0.06 0.06 0.35" pos="0.45 0 0.35"
          material="obstacle"/>
  </worldbody>
</mujoco>
