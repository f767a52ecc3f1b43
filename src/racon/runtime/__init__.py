"""What the services share: settings, gRPC options, servers, health and logging."""
