"""Serving simulated characters to game clients: sessions, the batched controller, its clock.

Pure library (no gRPC here): ``racon.api.controller_service`` puts it on the wire.
"""
