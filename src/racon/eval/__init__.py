"""Evaluation: metrics (pure), scripted goal courses, and running a policy on them."""
