<!--
  The reach task of Liu et al. (2021): the UR5 on a table, a pink target disc that never
  collides (a mocap body the environment moves on every reset), light and a camera.
  The table top is the plane z = 0; the arm's base stands on it at the origin.
-->
<mujoco model="ur5_reach">
  <include file="ur5.xml"/>

  <statistic center="0 0 0.3" extent="1.2"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.38" rgb2="0.28 0.3 0.34"
             width="300" height="300"/>
    <material name="table" texture="grid" texrepeat="6 6" reflectance="0.05"/>
    <material name="floor" rgba="0.15 0.15 0.17 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.6 -0.8 2.0" dir="-0.3 0.4 -1" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" type="plane" size="3 3 0.05" pos="0 0 -0.75" material="floor"
          contype="1" conaffinity="1"/>
    <geom name="table" type="box" size="1.0 1.0 0.02" pos="0 0 -0.02" material="table"
          contype="1" conaffinity="1"/>
    <camera name="overview" pos="1.55 -1.45 1.15" xyaxes="0.68 0.73 0 -0.33 0.31 0.89"/>
    <body name="target" mocap="true" pos="0.4 0.2 0.1">
      <geom name="target_disc" type="cylinder" size="0.03 0.002" rgba="1 0.4 0.7 1"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>

  <contact>
    <exclude body1="world" body2="base"/>
  </contact>
</mujoco>
