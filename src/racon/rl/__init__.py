"""Learning: PPO for both policies and the retrieval-augmented discriminator (no network code)."""
