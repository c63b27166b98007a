"""Package data: ``paper_reference.toml``, the seed's quoted values (see quadrig_mj.resources)."""
