<!--
  The pushed object for mjx_robust's push-franka scenario: an upright bottle-like body.

  Its shape is a 16-sided convex prism of unit apothem (the distance from the axis to each flat
  side is 1) and unit height, centred on the body origin, with a flat side facing -x (where the
  pusher comes from) and one facing +x (the edge it tips about). Why a prism and not a cylinder:
  in MJX 3.17 cylinder contacts against a capsule or sphere go through the SDF path, whose
  derivatives came out NaN, and box-cylinder has no collision function at all; a convex mesh uses
  MJX's convex (SAT) colliders, whose derivatives are finite. The true radius r and height h are
  applied per sample by scaling the vertices by (r, r, h): in MJX functionally (see
  mjx_robust.push.scene.PushScene.object_model), on CPU MuJoCo by recompiling with mesh scale.
  Mass, centre-of-mass height and inertia are set per sample too; the values below are
  placeholders for a 0.15 m tall, 0.175 m radius, 0.5 kg object.
  The scene gives the object its free joint when it attaches this file (PyMJCF puts the joint on
  the attachment frame). Its geom collides only through the scene's <pair>s.
-->
<mujoco model="push_bottle">
  <asset>
    <mesh name="unit_prism" vertex="
      1.000000 0.198912 -0.500000  0.847759 0.566454 -0.500000  0.566454 0.847759 -0.500000  0.198912 1.000000 -0.500000
      -0.198912 1.000000 -0.500000  -0.566454 0.847759 -0.500000  -0.847759 0.566454 -0.500000  -1.000000 0.198912 -0.500000
      -1.000000 -0.198912 -0.500000  -0.847759 -0.566454 -0.500000  -0.566454 -0.847759 -0.500000  -0.198912 -1.000000 -0.500000
      0.198912 -1.000000 -0.500000  0.566454 -0.847759 -0.500000  0.847759 -0.566454 -0.500000  1.000000 -0.198912 -0.500000
      1.000000 0.198912 0.500000  0.847759 0.566454 0.500000  0.566454 0.847759 0.500000  0.198912 1.000000 0.500000
      -0.198912 1.000000 0.500000  -0.566454 0.847759 0.500000  -0.847759 0.566454 0.500000  -1.000000 0.198912 0.500000
      -1.000000 -0.198912 0.500000  -0.847759 -0.566454 0.500000  -0.566454 -0.847759 0.500000  -0.198912 -1.000000 0.500000
      0.198912 -1.000000 0.500000  0.566454 -0.847759 0.500000  0.847759 -0.566454 0.500000  1.000000 -0.198912 0.500000"/>
  </asset>
  <worldbody>
    <body name="bottle">
      <inertial pos="0 0 0" mass="0.5" diaginertia="0.00477 0.00477 0.00766"/>
      <geom name="bottle_geom" type="mesh" mesh="unit_prism" contype="0" conaffinity="0" rgba="0.2 0.55 0.35 1"/>
      <site name="bottle_base" pos="0 0 -0.5" size="0.004"/>
    </body>
  </worldbody>
</mujoco>
