"""The wire: generated racon.v1 protobuf modules (``racon.api.v1``, by ``make proto``),
conversion between messages and library values, servicers and gRPC clients."""
