"""Generated protobuf and gRPC modules (package racon.v1)."""
