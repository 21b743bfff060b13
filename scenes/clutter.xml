<!--
  Obstacle scene "clutter": three boxes whose positions, yaws and sizes every episode draws
  from its key (EnvConfig obstacle_radius, obstacle_half_width, obstacle_height). Each box is a
  mocap body; the sizes here are placeholders that the environment's draw replaces.
-->
<mujoco model="ur5_clutter">
  <include file="reach.xml"/>
  <asset>
    <material name="obstacle" rgba="0.3 0.65 0.45 1"/>
  </asset>
  <worldbody>
    <body name="obstacle_0" mocap="true" pos="0.5 0.4 0.1">
      <geom name="obstacle_0" type="box" size="0.05 0.05 0.1" material="obstacle"/>
    </body>
    <body name="obstacle_1" mocap="true" pos="-0.5 0.4 0.1">
      <geom name="obstacle_1" type="box" size="0.05 0.05 0.1" material="obstacle"/>
    </body>
    <body name="obstacle_2" mocap="true" pos="0 -0.5 0.1">
      <geom name="obstacle_2" type="box" size="0.05 0.05 0.1" material="obstacle"/>
    </body>
  </worldbody>
</mujoco>
