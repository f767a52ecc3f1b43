"""The web gateway: the viewer's page, its geometry, and a WebSocket bridge to the controller.

Browsers cannot open gRPC bidirectional streams, so the gateway holds one
``ControllerService/Drive`` stream per WebSocket and converts at the edge: goals arrive as
JSON, frames leave as JSON (``frames``). ``model`` exports the humanoid's geometry from the
same MJCF the simulation compiles, ``recording`` writes and replays frame files, ``app``
is the HTTP/WebSocket application and ``server`` runs it (``racon view``, ``racon replay``).
"""
