apiVersion: v1
kind: Namespace
metadata:
  name: racon
  labels:
    # Every racon pod runs as a non-root user without privilege escalation.
    pod-security.kubernetes.io/enforce: restricted
