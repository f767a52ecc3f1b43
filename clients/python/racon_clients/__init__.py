"""Python game clients of the RACon controller (``racon gamepad``, ``racon record``,
``racon loadgen``). They talk gRPC to ``racon.v1.ControllerService`` through
``racon.api.controller_client`` and share :class:`~racon_clients.stream.DriveStream`."""
