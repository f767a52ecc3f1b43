"""What the services share: settings, gRPC options, servers and clients, health, logging
and Redis change notifications."""
