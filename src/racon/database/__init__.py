"""Clip databases: building, storing and inspecting the key/value tables of retrieval."""
