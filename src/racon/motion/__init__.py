"""Motion data: importers, retargeting onto the humanoid, the shared motion representation."""
