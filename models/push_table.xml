<!--
  The table for mjx_robust's push-franka scenario. Its top is the plane z = 0 (the arm's base
  stands on it at the origin). The plane collides with the pushed object only, through the
  scene's <pair> (which sets the object-table friction per sample); the box beneath is visual.
-->
<mujoco model="push_table">
  <worldbody>
    <body name="table">
      <geom name="table_top" type="plane" size="0.8 0.6 0.01" pos="0.45 0 0" contype="0" conaffinity="0" rgba="0.6 0.5 0.4 1"/>
      <geom name="table_slab" type="box" size="0.8 0.6 0.02" pos="0.45 0 -0.0201" contype="0" conaffinity="0" group="2" rgba="0.55 0.45 0.35 1"/>
    </body>
  </worldbody>
</mujoco>
