# The compose set-up of the service. Only the shared registry exists so far; the
# retriever, controller and trainer services are added by their issues.
services:
  redis:
    image: redis:7.2-alpine
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 2s
      retries: 10

volumes:
  redis-data:
