"""Package data: the rig model ``rig.xml`` and its scene ``scene.xml`` (see quadrig_mj.resources)."""
