"""RACon motion service: retrieval-augmented physics character control."""

__version__ = "0.1.0"
