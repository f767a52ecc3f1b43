"""Importers: each turns one source format into a ``PoseSequence`` of the humanoid."""
