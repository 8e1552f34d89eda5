"""Stage 1 recipe placeholder until omega0.models.vlm lands (replaced below)."""
