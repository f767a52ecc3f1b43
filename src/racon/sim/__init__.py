"""Physics simulation of the humanoid (MuJoCo)."""
