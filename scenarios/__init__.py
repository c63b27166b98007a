"""Package data: the built-in scenarios, one ``*.toml`` file each (see quadrig_mj.resources)."""
