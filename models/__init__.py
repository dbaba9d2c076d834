"""MJCF models shipped with mjx_robust (installed as ``mjx_robust.models``)."""
